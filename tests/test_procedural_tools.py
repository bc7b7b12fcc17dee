"""Procedural excavation tools: closed meshes, mass properties, contact queries, parameters,
determinism, validation, the held-out set and the MuJoCo body.

Invariant tests run over a registry of tools (sampled seeds, forced toothed/lipped/worn variants,
the named tools); each parameter has a perturbation that must change the geometry, and the main
ones a direction ("wider -> wider bounding box").
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.spatial
import trimesh

from regolith_sim.procedural import export, heldout, mesh, scoop
from regolith_sim.procedural.scoop import ScoopParams, generate_tool, tool_from_seed

# A base tool with every optional feature on, so that every parameter acts on it.
RICH = ScoopParams(edge_crease=0.3, vertex_crease=0.3, mouth_tilt=0.2, plan_taper=0.15, mount_angle=0.03,
                   front_linear=0.1, back_linear=-0.1, side_linear=0.1,
                   has_lip=True, has_teeth=True, tooth_count=6, edge_blunting=0.001,
                   tooth_broken_fraction=0.3, tooth_missing_fraction=0.2, material_loss=0.5,
                   material_loss_position=0.3, floor_abrasion=0.2, wear_seed=3)
PLAIN = ScoopParams(edge_crease=0.3, vertex_crease=0.3)
TOOTHED = dataclasses.replace(PLAIN, has_teeth=True, tooth_count=7, wear_seed=3, material_loss_position=0.62)


def tool_hash(tool: scoop.Tool) -> str:
    digest = hashlib.sha256()
    for array in (tool.vertices, tool.faces, tool.center_of_mass, tool.inertia, tool.tool_center_point):
        digest.update(np.ascontiguousarray(array).tobytes())
    return digest.hexdigest()


def sweep_params() -> list[tuple[str, ScoopParams]]:
    """Seeded tools plus forced variants: toothed, lipped+toothed, heavily worn."""
    out = [(f"seed:{s}", scoop.sample_tool_params(np.random.default_rng(s))) for s in range(120)]
    for s in range(120, 160):
        p = scoop.sample_tool_params(np.random.default_rng(s))
        wear = dict(edge_blunting=0.0025, tooth_broken_fraction=0.35, tooth_missing_fraction=0.15,
                    material_loss=0.8, floor_abrasion=0.4, wear_seed=s)
        variant = dataclasses.replace(p, has_teeth=True, has_lip=s % 2 == 0, **(wear if s % 3 else {}))
        layout = scoop.layout._Layout(variant, check=False)
        fit = int(variant.tooth_span * layout.cutting_edge_length() * 0.9 / variant.tooth_width)
        variant = dataclasses.replace(variant, tooth_count=max(1, min(variant.tooth_count, fit)))
        out.append((f"variant:{s}", variant))
    return out


# ----------------------------------------------------------------------------------------------
# Meshes


def test_parameter_set_is_complete():
    assert len(scoop.PARAMETER_NAMES) >= 40
    assert set(scoop.PARAMETER_RANGES) == set(scoop.PARAMETER_NAMES)
    assert set(scoop.SAMPLING_DISTRIBUTION) == set(scoop.PARAMETER_NAMES)
    scoop.validate(ScoopParams())


def test_sampled_tools_are_closed_oriented_meshes():
    """160 tools (a third of them toothed, many worn): watertight, consistently oriented, one
    piece, positive volume, no degenerate faces, all below the flange plane."""
    n_teeth = n_worn = 0
    for label, params in sweep_params():
        tool = generate_tool(params, name=label)
        check = mesh.check_mesh(tool.vertices, tool.faces)
        assert check.watertight and check.consistently_oriented, label
        assert check.n_components == 1, label
        assert check.signed_volume > 0 and abs(check.signed_volume - tool.volume) < 1e-12, label
        altitude, _ = mesh._altitudes(tool.vertices, tool.faces)
        assert altitude.min() > 1e-8, f"{label}: sliver face (altitude {altitude.min():.2e} m)"
        assert len(np.unique(np.sort(tool.faces, axis=1), axis=0)) == len(tool.faces), label
        assert tool.vertices[:, 2].min() == pytest.approx(0.0, abs=1e-9), label  # the mount plate's face
        assert np.isclose(np.linalg.norm(tool.mouth_direction), 1.0)
        lo, hi = tool.bounds()
        tcp = tool.tool_center_point
        assert np.all(lo - 1e-6 <= tcp) and np.all(tcp <= hi + 1e-6), label
        assert tool.tool_center_point[2] > params.mount_plate_thickness
        n_teeth += params.has_teeth
        n_worn += params.material_loss > 0 or params.edge_blunting > 0
    assert n_teeth >= 40 and n_worn >= 40


@pytest.mark.parametrize("name", list(heldout.HELDOUT_NAMES) + ["specialist"])
def test_mass_properties_agree_with_trimesh(name):
    tool = heldout.tool_by_name(name)
    reference = trimesh.Trimesh(tool.vertices, tool.faces, process=False)
    reference.density = tool.density
    assert reference.is_watertight and reference.is_winding_consistent and reference.is_volume
    assert tool.volume == pytest.approx(reference.volume, rel=1e-6)
    assert tool.mass == pytest.approx(reference.mass, rel=1e-6)
    np.testing.assert_allclose(tool.center_of_mass, reference.center_mass, rtol=0, atol=1e-6 * 0.1)
    scale = np.abs(reference.moment_inertia).max()
    np.testing.assert_allclose(tool.inertia, reference.moment_inertia, rtol=0, atol=1e-6 * scale)
    eigen = np.linalg.eigvalsh(tool.inertia)
    assert eigen.min() > 0 and eigen.max() <= eigen.sum() - eigen.max() + 1e-12  # triangle inequality
    assert tool.mass == pytest.approx(tool.density * tool.volume)


def test_density_scales_mass_only():
    light = generate_tool(PLAIN, density=1000.0)
    heavy = generate_tool(PLAIN, density=8000.0)
    assert heavy.mass / light.mass == pytest.approx(8.0)
    np.testing.assert_allclose(heavy.inertia, 8.0 * light.inertia, rtol=1e-12)
    np.testing.assert_array_equal(heavy.vertices, light.vertices)
    assert generate_tool(PLAIN).density == scoop.DEFAULT_DENSITY == 2700.0


def test_inside_outside_and_signed_distance_agree_with_the_mesh():
    tool = generate_tool(RICH)
    reference = tool.to_trimesh()
    rng = np.random.default_rng(0)
    lo, hi = tool.bounds()
    near_surface = tool.vertices[rng.integers(0, len(tool.vertices), 150)] + rng.normal(0, 0.002, (150, 3))
    points = np.concatenate([rng.uniform(lo - 0.01, hi + 0.01, (300, 3)), near_surface])
    sd = tool.signed_distance(points)
    # Exact: brute force over every triangle with trimesh's own closest-point code.
    triangles = tool.vertices[tool.faces]
    def brute_force(p):
        closest = trimesh.triangles.closest_point(triangles, np.tile(p, (len(triangles), 1)))
        return np.linalg.norm(closest - p, axis=1).min()
    brute = np.array([brute_force(p) for p in points])
    np.testing.assert_allclose(np.abs(sd), brute, rtol=0, atol=1e-12)
    # trimesh's pruned query may miss the closest triangle (never reports a smaller distance).
    approximate = -trimesh.proximity.signed_distance(reference, points)
    assert np.all(np.abs(sd) <= np.abs(approximate) + 1e-12) and np.abs(sd - approximate).max() < 1e-4
    clear = np.abs(sd) > 1e-5  # ray tests are ill-posed right at the surface
    np.testing.assert_array_equal(tool.contains(points)[clear], reference.contains(points[clear]))
    np.testing.assert_array_equal(sd[clear] < 0, reference.contains(points[clear]))
    assert (sd < 0).sum() > 50  # the sample does hit the thin walls


def test_sdf_grid_is_exact_near_the_surface():
    tool = generate_tool(TOOTHED)
    grid = tool.sdf(resolution=0.004)
    assert grid.values.dtype == np.float32 and grid.values.ndim == 3
    points = grid.points()
    assert points.shape == grid.values.shape + (3,)
    lo, hi = tool.bounds()
    assert np.all(points[0, 0, 0] <= lo) and np.all(points[-1, -1, -1] >= hi)
    flat_points, flat_values = points.reshape(-1, 3), grid.values.ravel()
    rng = np.random.default_rng(1)
    band = np.nonzero(np.abs(flat_values) < grid.band)[0]
    far = np.nonzero(np.abs(flat_values) >= grid.band)[0]
    pick_band = rng.choice(band, 600, replace=False)
    pick_far = rng.choice(far, 300, replace=False)
    exact_band = tool.signed_distance(flat_points[pick_band])
    exact_far = tool.signed_distance(flat_points[pick_far])
    np.testing.assert_allclose(flat_values[pick_band], exact_band, atol=1e-6)  # float32 of exact
    assert np.abs(flat_values[pick_far] - exact_far).max() < grid.voxel_size
    assert np.all(np.sign(flat_values[pick_far]) == np.sign(exact_far))
    assert (flat_values < 0).sum() > 0
    # Trilinear samples at surface points are within a fraction of a voxel of zero.
    on_surface = tool.vertices[rng.integers(0, len(tool.vertices), 300)]
    assert np.abs(grid.sample(on_surface)).max() < 0.5 * grid.voxel_size
    assert tool.sdf(resolution=0.004) is grid  # cached per resolution


# ----------------------------------------------------------------------------------------------
# Determinism and seeds


def test_same_seed_gives_bit_identical_tool():
    first = tool_from_seed(12345)
    scoop.layout._layout.cache_clear()
    second = tool_from_seed(12345)
    assert tool_hash(first) == tool_hash(second)
    assert first.params == second.params
    assert tool_hash(tool_from_seed(12346)) != tool_hash(first)
    code = ("import hashlib, numpy as np; from regolith_sim.procedural import tool_from_seed; "
            "t = tool_from_seed(12345); d = hashlib.sha256(); "
            "[d.update(np.ascontiguousarray(a).tobytes()) for a in "
            "(t.vertices, t.faces, t.center_of_mass, t.inertia, t.tool_center_point)]; print(d.hexdigest())")
    other_process = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert other_process.returncode == 0, other_process.stderr
    assert other_process.stdout.strip() == tool_hash(first)


def test_seed_ranges():
    assert scoop.is_training_seed(0) and scoop.is_training_seed(2**31 - 1)
    assert not scoop.is_training_seed(scoop.HELDOUT_SEED_START)
    for bad in (-1, 2**63, 1.5, "3", True):
        with pytest.raises(ValueError, match="seed"):
            tool_from_seed(bad)


# ----------------------------------------------------------------------------------------------
# Every parameter changes the geometry; the main ones the way their name says

PERTURBATIONS = {
    "height": 0.14, "width": 0.17, "depth": 0.17, "mouth_opening": 1.2, "mouth_tilt": 0.35,
    "edge_crease": 0.6, "vertex_crease": 0.6, "front_linear": 0.25, "front_exponent": 1.5,
    "front_offset": 0.01, "back_linear": 0.15, "back_exponent": 1.5, "back_offset": 0.01,
    "side_linear": -0.15, "side_exponent": 1.5,
    "side_offset": 0.01, "side_direction": -1, "plan_taper": 0.25, "wall_thickness": 0.003,
    "base_thickness_ratio": 1.4, "has_lip": False, "lip_length": 0.03, "lip_angle": -0.4, "lip_width": 0.8,
    "lip_taper": 0.8, "lip_tip_thickness": 0.6, "has_teeth": False, "tooth_count": 5, "tooth_length": 0.024,
    "tooth_width": 0.006, "tooth_thickness": 0.003, "tooth_inset": 0.009, "tooth_taper": 1.5,
    "tooth_tip_thinning": 0.2, "tooth_span": 0.8, "tooth_angle": -0.15, "mount_offset_x": 0.01,
    "mount_standoff": 0.022, "mount_angle": -0.02, "mount_radius": 0.045, "mount_plate_thickness": 0.012,
    "neck_radius_ratio": 0.75, "edge_blunting": 0.002, "tooth_broken_fraction": 0.5,
    "tooth_missing_fraction": 0.45, "material_loss": 0.9, "material_loss_position": 0.55,
    "floor_abrasion": 0.45, "wear_seed": 4,
}


def test_every_parameter_changes_the_geometry():
    assert set(PERTURBATIONS) == set(scoop.PARAMETER_NAMES)
    base = generate_tool(RICH)
    for name, value in PERTURBATIONS.items():
        assert getattr(RICH, name) != value, name
        tool = generate_tool(dataclasses.replace(RICH, **{name: value}))
        same = (tool.vertices.shape == base.vertices.shape
                and np.allclose(tool.vertices, base.vertices, atol=1e-7))
        assert not same, f"{name} does not change the mesh"
        moved, _ = scipy.spatial.cKDTree(base.vertices).query(tool.vertices)
        assert moved.max() > 1e-6, f"{name} only re-triangulates the mesh"  # the surface itself moved


def _extent(tool):
    lo, hi = tool.bounds()
    return hi - lo


def _tooth_count(tool: scoop.Tool, fraction: float = 0.5) -> int:
    """Pieces of the solid beyond a plane crossing the teeth (between the edge and the tips)."""
    p = tool.params
    d = tool.mouth_direction
    origin = tool.tool_center_point - d * (p.tooth_length - p.edge_blunting) * fraction
    beyond = mesh.to_manifold(tool.vertices, tool.faces).trim_by_plane(d, float(d @ origin))
    return len(beyond.decompose())


def test_parameters_act_the_way_their_names_say():
    def tool(**change):
        return generate_tool(dataclasses.replace(PLAIN, **change))

    # Size: the mouth opens along +x, the width is y, the body hangs along +z.
    assert _extent(tool(width=0.17))[1] > _extent(tool(width=0.13))[1] + 0.039
    assert _extent(tool(depth=0.17))[0] > _extent(tool(depth=0.13))[0] + 0.039
    assert _extent(tool(height=0.14))[2] > _extent(tool(height=0.11))[2] + 0.029
    assert tool(wall_thickness=0.005).volume > tool(wall_thickness=0.003).volume * 1.3
    assert tool(base_thickness_ratio=1.5).volume > tool(base_thickness_ratio=1.0).volume
    # A wider mouth: a wider cross-section just inside the rim.
    def rim_width(t):
        d = t.mouth_direction
        near_rim = t.vertices[t.vertices @ d > t.tool_center_point @ d - 0.01]
        return np.ptp(near_rim[:, 1])
    assert rim_width(tool(mouth_opening=1.3)) > rim_width(tool(mouth_opening=0.8)) + 0.05
    # Sharper creases keep more material in the corners.
    assert tool(edge_crease=0.9).volume > tool(edge_crease=0.1).volume
    # Mount: standoff, offset, angle, lateral offset move the body as named.
    delta = tool(mount_standoff=0.025).tool_center_point - tool(mount_standoff=0.01).tool_center_point
    np.testing.assert_allclose(delta, [0.0, 0.0, 0.015], atol=1e-9)
    delta = tool(mount_offset_x=0.01).tool_center_point - tool(mount_offset_x=-0.01).tool_center_point
    np.testing.assert_allclose(delta, [0.02, 0.0, 0.0], atol=1e-9)
    delta = tool(side_offset=0.01).tool_center_point - tool(side_offset=-0.01).tool_center_point
    np.testing.assert_allclose(delta, [0.0, 0.02, 0.0], atol=1e-9)
    assert tool(mount_angle=0.08).mouth_direction[2] < -0.07  # the mouth turns toward the flange
    assert tool(mouth_tilt=0.4).mouth_direction[2] < -0.35
    assert tool(mouth_tilt=0.4).volume < tool(mouth_tilt=0.0).volume
    # The plan taper widens the cutting-edge side (far from the flange) with side_direction +1.
    for direction in (1, -1):
        tapered = tool(plan_taper=0.3, side_direction=direction)
        z, top = tapered.vertices[:, 2], PLAIN.mount_plate_thickness + PLAIN.mount_standoff
        height = z.max() - top
        def half_width(a, b):
            return np.abs(tapered.vertices[(z > top + a * height) & (z < top + b * height), 1]).max()
        assert (half_width(0.7, 0.85) - half_width(0.15, 0.3)) * direction > 0.01, direction
    # Lip and teeth reach farther out of the mouth the longer they are.
    def reach(**change):
        return tool(**change).bounds()[1][0]
    assert reach(has_lip=True, lip_length=0.04) > reach(has_lip=True, lip_length=0.01) + 0.025
    assert reach(has_teeth=True, tooth_length=0.03) > reach(has_teeth=True, tooth_length=0.01) + 0.015


def test_more_teeth_give_more_tooth_components():
    counts = [_tooth_count(generate_tool(dataclasses.replace(TOOTHED, tooth_count=n))) for n in (2, 4, 7, 10)]
    assert counts == [2, 4, 7, 10]
    worn = generate_tool(dataclasses.replace(TOOTHED, tooth_count=8, tooth_missing_fraction=0.3,
                                             tooth_broken_fraction=0.3))
    f = worn.features
    assert f["teeth_missing"] > 0 and f["teeth_broken"] > 0
    assert f["teeth_intact"] + f["teeth_broken"] + f["teeth_missing"] == 8
    assert _tooth_count(worn, 0.9) == f["teeth_intact"] + f["teeth_broken"]  # stubs near the edge
    assert _tooth_count(worn, 0.1) == f["teeth_intact"]  # only intact teeth near the tips


@pytest.mark.parametrize("name,values", [
    ("edge_blunting", (0.0, 0.001, 0.002, 0.004)),
    ("tooth_broken_fraction", (0.0, 0.3, 0.6, 1.0)),
    ("tooth_missing_fraction", (0.0, 0.3, 0.6, 1.0)),
    ("material_loss", (0.0, 0.3, 0.6, 1.0)),
    ("floor_abrasion", (0.0, 0.2, 0.4, 0.6)),
])
def test_more_wear_gives_less_volume(name, values):
    volumes = [generate_tool(dataclasses.replace(TOOTHED, **{name: v})).volume for v in values]
    assert all(b <= a + 1e-12 for a, b in zip(volumes, volumes[1:])), volumes
    assert volumes[-1] < volumes[0]


# ----------------------------------------------------------------------------------------------
# Validation


@pytest.mark.parametrize("name,value", [
    ("width", 0.5), ("depth", 0.0), ("wall_thickness", -0.001), ("mouth_opening", float("nan")),
    ("edge_crease", 1.5), ("tooth_count", 0), ("mount_angle", 0.5), ("lip_angle", 1.0), ("height", "big"),
])
def test_out_of_range_parameters_are_rejected(name, value):
    with pytest.raises(ValueError, match=name):
        generate_tool(dataclasses.replace(PLAIN, **{name: value}))
    lo, hi = scoop.PARAMETER_RANGES[name]
    with pytest.raises(ValueError, match=rf"\[{lo}, {hi}\]"):
        scoop.validate(dataclasses.replace(PLAIN, **{name: value}))


def test_inconsistent_parameters_are_rejected():
    with pytest.raises(ValueError, match="teeth wider than the mouth"):
        scoop.validate(dataclasses.replace(PLAIN, has_teeth=True, tooth_count=20, tooth_width=0.012))
    with pytest.raises(ValueError, match="must not exceed 1"):
        scoop.validate(dataclasses.replace(PLAIN, tooth_broken_fraction=0.7, tooth_missing_fraction=0.5))
    with pytest.raises(ValueError, match="mount_offset_x"):
        scoop.validate(dataclasses.replace(PLAIN, mount_offset_x=0.07))
    with pytest.raises(ValueError, match="behind the mount plate"):
        scoop.validate(dataclasses.replace(PLAIN, mount_angle=0.3, mount_standoff=0.003))
    with pytest.raises(ValueError, match="cross-section collapses"):
        scoop.validate(dataclasses.replace(PLAIN, height=0.04, mouth_opening=0.5, wall_thickness=0.012))
    with pytest.raises(ValueError, match="side_direction"):
        scoop.validate(dataclasses.replace(PLAIN, side_direction=0))
    with pytest.raises(ValueError, match="has_lip"):
        scoop.validate(dataclasses.replace(PLAIN, has_lip=1))
    with pytest.raises(ValueError, match="density"):
        generate_tool(PLAIN, density=0.0)


# ----------------------------------------------------------------------------------------------
# Named tools


def test_heldout_set():
    tools = heldout.heldout_tools()
    assert list(tools) == ["pcg_a", "pcg_b", "pcg_c", "pcg_d", "flat_shovel", "toothed_bucket",
                           "deep_round_scoop", "narrow_trenching_scoop"]
    for name, seed in heldout.HELDOUT_PROCEDURAL_SEEDS.items():
        assert seed >= scoop.HELDOUT_SEED_START and not scoop.is_training_seed(seed)
        assert tool_hash(tools[name]) == tool_hash(tool_from_seed(seed))
    for name, params in heldout.MANUAL_DESIGNS.items():
        assert scoop.outside_training_support(params), f"{name} could come out of the training distribution"
    for seed in range(50):  # the check itself: sampled tools are inside the support
        assert not scoop.outside_training_support(scoop.sample_tool_params(np.random.default_rng(seed)))
    assert tools["toothed_bucket"].features["teeth_intact"] == 6
    assert all(t.name == n for n, t in tools.items())
    hashes = {tool_hash(t) for t in tools.values()} | {tool_hash(heldout.specialist_tool())}
    assert len(hashes) == 9


def test_tool_by_name():
    assert heldout.tool_by_name("specialist") is heldout.specialist_tool()
    assert heldout.specialist_tool().name == heldout.SPECIALIST_NAME == "specialist"
    assert heldout.tool_by_name("flat_shovel") is heldout.heldout_tools()["flat_shovel"]
    assert tool_hash(heldout.tool_by_name("seed:7")) == tool_hash(tool_from_seed(7))
    assert heldout.tool_by_name(" seed:7 ").name == "seed:7"
    for bad in ("", "   ", "seed:", "seed:-3", "seed:x1", "shovel", f"seed:{2**64}", None):
        with pytest.raises(ValueError):
            heldout.tool_by_name(bad)


def test_named_tools_build_in_mujoco():
    from regolith_sim.arm import ArmPhysics

    thin = generate_tool(dataclasses.replace(TOOTHED, wall_thickness=0.0012), name="seed:thin wall")
    tools = [*heldout.heldout_tools().values(), heldout.specialist_tool(), thin, tool_from_seed(3)]
    for tool in tools:
        body = tool.to_tool_body()
        arm = ArmPhysics(tool=body)
        model_body = arm.model.body(body.name)
        assert model_body.mass[0] == pytest.approx(tool.mass)
        for _ in range(5):
            arm.step(np.zeros(7))
        assert np.all(np.isfinite(arm.q))


# ----------------------------------------------------------------------------------------------
# Files


def test_export_round_trip(tmp_path):
    tool = heldout.tool_by_name("toothed_bucket")
    paths = export.export_tool(tool, tmp_path)
    for kind in ("stl", "obj"):
        loaded = trimesh.load(paths[kind], force="mesh")
        assert loaded.is_watertight
        assert loaded.volume == pytest.approx(tool.volume, rel=1e-5)
    summary = json.loads(paths["json"].read_text())
    assert summary["name"] == "toothed_bucket"
    assert ScoopParams(**summary["params"]) == tool.params
    assert summary["mass_kg"] == pytest.approx(tool.mass)
    np.testing.assert_allclose(summary["inertia_kg_m2"], tool.inertia)
    np.testing.assert_allclose(summary["tool_center_point_m"], tool.tool_center_point)
