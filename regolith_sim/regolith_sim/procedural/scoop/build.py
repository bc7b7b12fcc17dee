"""The tool: generate_tool() builds a scoop's closed mesh from its layout with manifold3d booleans, with
its mass properties and signed distance grid (Tool); tool_from_seed() is the procedural tool of a seed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from regolith_sim.procedural import mesh as meshlib
from regolith_sim.procedural.scoop.layout import EdgeCurve, _Layout, _layout, validate
from regolith_sim.procedural.scoop.params import DEFAULT_DENSITY, MAX_SEED, ScoopParams
from regolith_sim.procedural.scoop.sampling import sample_tool_params


@dataclasses.dataclass(frozen=True, eq=False)
class Tool:
    """A closed triangle mesh in the flange frame with its mass properties and contact data."""

    name: str
    params: ScoopParams
    vertices: np.ndarray  # (V, 3) float64, m
    faces: np.ndarray  # (F, 3) int64, counter-clockwise from outside
    mass: float  # kg
    center_of_mass: np.ndarray  # (3,) m
    inertia: np.ndarray  # (3, 3) kg m^2 about the center of mass, flange axes
    density: float  # kg/m^3
    tool_center_point: np.ndarray  # (3,) m, center of the cutting edge (tooth tips if toothed)
    mouth_direction: np.ndarray  # (3,) unit, the way the mouth opens
    volume: float  # m^3
    features: dict = dataclasses.field(default_factory=dict)  # counts and lengths, for tests/logs
    _cache: dict = dataclasses.field(default_factory=dict, repr=False)

    def to_tool_body(self):
        """The rigid body for regolith_sim.arm.ArmPhysics (MuJoCo body and mesh named safely)."""
        from regolith_sim.arm import ToolBody
        safe = "".join(ch if ch.isalnum() or ch in "_-" else "_" for ch in self.name) or "tool"
        return ToolBody(vertices=self.vertices.copy(), faces=self.faces.astype(np.int32),
                        mass=self.mass, center_of_mass=self.center_of_mass.copy(),
                        inertia=self.inertia.copy(), name=f"tool_{safe}")

    def sdf(self, resolution: float = 0.002, padding: float | None = None,
            band_voxels: float = 2.0) -> meshlib.SignedDistanceGrid:
        """Signed distance grid (negative inside), exact within band_voxels of the surface."""
        key = ("sdf", float(resolution), padding, float(band_voxels))
        if key not in self._cache:
            self._cache[key] = meshlib.compute_sdf_grid(self.vertices, self.faces, resolution, padding,
                                                        band_voxels)
        return self._cache[key]

    def signed_distance(self, points: np.ndarray) -> np.ndarray:
        """Exact signed distance (m, negative inside) of points (N, 3) in the flange frame."""
        return meshlib.signed_distance(points, self.vertices, self.faces)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Inside test (winding number) for points (N, 3) in the flange frame."""
        return meshlib.winding_number(points, self.vertices, self.faces) > 0.5

    def bounds(self) -> np.ndarray:
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def to_trimesh(self):
        import trimesh
        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def generate_tool(params: ScoopParams, name: str = "tool", density: float = DEFAULT_DENSITY) -> Tool:
    """Build the scoop described by params (validated) in the flange frame."""
    if isinstance(density, bool) or not isinstance(density, (int, float, np.integer, np.floating)) \
            or not 100.0 <= density <= 25000.0:
        raise ValueError(f"density={density!r} kg/m^3 is out of range: valid range is [100, 25000]")
    validate(params)
    layout = _layout(params)
    p = params
    solids = _build_body(layout)
    rotation, translation = layout.flange_from_construction()
    matrix = meshlib.transform_matrix(rotation, translation)
    body = solids["body"].transform(matrix)
    cavity = solids["cavity"].transform(matrix)
    # Mount: hull of the flange plate and the neck's end inside the back wall.
    angles = np.linspace(0.0, 2 * np.pi, 48, endpoint=False)
    circle = np.stack([np.cos(angles), np.sin(angles)], 1)
    plate = np.concatenate([np.column_stack([p.mount_radius * circle, np.full(48, z)])
                            for z in (0.0, p.mount_plate_thickness)])
    r = layout.neck_radius
    neck_end = np.column_stack([np.full(48, layout.neck_end_x), r * circle[:, 0],
                                layout.neck_z + r * circle[:, 1]])
    adapter = meshlib.hull(np.concatenate([plate, neck_end @ rotation.T + translation])) - cavity
    solid = body + adapter
    # Keep what is still attached to the flange (wear can break fragments off).
    parts = solid.decompose()
    if len(parts) > 1:
        attached = [s for s in parts if s.bounding_box()[2] <= 0.5 * p.mount_plate_thickness]
        solid = max(attached or parts, key=lambda s: s.volume())
    vertices, faces = meshlib.clean_mesh(*meshlib.from_manifold(solid.set_tolerance(1e-6)))
    mp = meshlib.mass_properties(vertices, faces, density)
    # Tool center point: center of the cutting edge (the tooth tips' line when toothed).
    edge = layout.cutting_edge
    center, _, direction, _ = edge.at(np.array([edge.length / 2]))
    tcp = center[0]
    if p.edge_blunting > 0:
        # The chamfer reaches the edge's mid-surface once it is deeper than half the thickness.
        across = min(p.edge_blunting, 0.8 * edge.thickness)
        tcp = tcp - p.edge_blunting * max(0.0, 1.0 - 0.5 * edge.thickness / across) * direction[0]
    if p.has_teeth:
        cb, sb = math.cos(p.tooth_angle), math.sin(p.tooth_angle)
        _, n_c, _, _ = edge.at(np.array([edge.length / 2]))
        d_tooth = cb * direction[0] - sb * n_c[0]
        tcp = tcp + max(p.tooth_length - p.edge_blunting, 0.0) * d_tooth
    # Wear may have broken off what the nominal point sits on: never put it beyond the actual tool.
    tcp_flange = rotation @ tcp + translation
    d_flange = rotation @ direction[0]
    overshoot = float(tcp_flange @ d_flange - (vertices @ d_flange).max())
    tcp_flange = tcp_flange - max(overshoot, 0.0) * d_flange
    tcp_flange = np.clip(tcp_flange, vertices.min(axis=0), vertices.max(axis=0))
    mouth = np.array([-math.sin(p.mouth_tilt), 0.0, math.cos(p.mouth_tilt)])
    features = dict(solids["features"])
    features.update(cutting_edge_length=edge.length, neck_radius=layout.neck_radius,
                    n_components_removed=len(parts) - 1)
    arrays = dict(vertices=vertices, faces=faces, center_of_mass=mp.center_of_mass, inertia=mp.inertia,
                  tool_center_point=tcp_flange, mouth_direction=rotation @ mouth)
    for value in arrays.values():
        value.setflags(write=False)  # tools are shared (cached by name): keep them immutable
    return Tool(name=name, params=params, mass=mp.mass, density=float(density), volume=mp.volume,
                features=features, **arrays)


def _build_body(layout: _Layout) -> dict:
    """CSG of the scoop body in the construction frame: shell, rim tilt, lip, teeth, wear."""
    p = layout.p
    outer = meshlib.to_manifold(*meshlib.loft(layout.outer_rings))
    cavity = meshlib.to_manifold(*meshlib.loft(layout.inner_rings))
    body = outer - cavity
    if p.mouth_tilt > 0:
        # Keep z <= rim_z(x): normal (tan, 0, -1) / |.|, keeping n . q >= n . (x_hinge, 0, depth).
        normal = np.array([layout.tan_tilt, 0.0, -1.0]) / math.hypot(layout.tan_tilt, 1.0)
        body = body.trim_by_plane(normal, float(normal @ [layout.x_hinge, 0.0, p.depth + 5e-4]))
    if layout.lip_sections is not None:
        body = body + meshlib.swept_hulls(layout.lip_sections)

    wear = np.random.default_rng(p.wear_seed)
    severity = wear.random(64)
    break_at = wear.uniform(0.25, 0.6, 64)
    break_tilt = wear.normal(0.0, 0.2, (64, 3))
    jitter = wear.uniform(-1.0, 1.0, 48)
    features = {"teeth_intact": 0, "teeth_broken": 0, "teeth_missing": 0}
    teeth = []
    for i, tooth in enumerate(layout.teeth):
        r = severity[i % 64]
        if r < p.tooth_missing_fraction:
            features["teeth_missing"] += 1
            continue
        solid = meshlib.hull(tooth["points"])
        d = tooth["direction"]
        broken = r < p.tooth_missing_fraction + p.tooth_broken_fraction
        features["teeth_broken" if broken else "teeth_intact"] += 1
        if broken:
            n = d + break_tilt[i % 64] - (break_tilt[i % 64] @ d) * d  # a slanted break
            n /= np.linalg.norm(n)
            cut = tooth["center"] + break_at[i % 64] * p.tooth_length * d
            solid = solid.trim_by_plane(-n, float(-n @ cut))
        if p.edge_blunting > 0:
            cut = tooth["center"] + (p.tooth_length - p.edge_blunting) * d
            solid = solid.trim_by_plane(-d, float(-d @ cut))
        teeth.append(solid)
    if teeth:
        body = body + meshlib.union_all(teeth)
    if p.edge_blunting > 0:
        body = body - _edge_chamfer(layout.cutting_edge, p.edge_blunting)
    if p.material_loss > 0:
        body = body - _broken_chunk(layout, jitter)
    return {"body": body, "cavity": cavity, "features": features}


def _edge_chamfer(edge: EdgeCurve, size: float):
    """Wedge along the outer corner of the cutting edge (the side that drags over the ground)."""
    eps = 3e-4
    corner = edge.points + 0.5 * edge.thickness * edge.normals
    n, d = edge.normals, edge.directions
    across = min(size, 0.8 * edge.thickness)
    sections = np.stack([corner + eps * (n + d), corner - across * n + eps * d, corner - size * d + eps * n],
                        axis=1)
    return meshlib.swept_hulls(sections)


def _broken_chunk(layout: _Layout, jitter: np.ndarray):
    """An irregular convex chunk centered on the rim, kept clear of the mount's neck."""
    p = layout.p
    ring = layout.outer_ring(np.array([p.depth]))[0]
    closed = np.vstack([ring, ring[:1]])
    length = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))])
    s = p.material_loss_position * length[-1]
    center = np.array([np.interp(s, length, closed[:, k]) for k in range(3)])
    center[2] = float(layout.rim_z(center[0]))
    radius = p.material_loss * 0.3 * min(p.height, p.width, p.depth)
    neck = np.array([layout.nominal(np.array([layout.neck_z]))[0][0], 0.0, layout.neck_z])
    clearance = np.linalg.norm(center - neck) - layout.neck_radius - layout.t
    radius = min(radius, 0.75 * max(clearance, 0.0))
    if radius < 1e-3:
        return meshlib.union_all([])
    n = len(jitter)
    k = np.arange(n) + 0.5
    polar, azimuth = np.arccos(1 - 2 * k / n), np.pi * (1 + 5**0.5) * k  # Fibonacci sphere
    unit = np.stack([np.cos(azimuth) * np.sin(polar), np.sin(azimuth) * np.sin(polar), np.cos(polar)], 1)
    return meshlib.hull(center + radius * (1.0 + 0.35 * jitter)[:, None] * unit)


def tool_from_seed(seed: int, density: float = DEFAULT_DENSITY) -> Tool:
    """The procedural tool of a seed (same seed, bit-identical tool). Training uses TRAINING_SEEDS."""
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= MAX_SEED:
        raise ValueError(f"seed must be an integer in [0, {MAX_SEED}], got {seed!r}")
    params = sample_tool_params(np.random.default_rng(int(seed)))
    return generate_tool(params, name=f"seed:{int(seed)}", density=density)

