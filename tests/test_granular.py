"""Physical validation of the granular solver against analytic results and conservation laws.

Tools here are analytic shapes (boxes, cups) with exact signed distance grids, so the checks do not
depend on the procedural tool generator.
"""

from __future__ import annotations

import numpy as np
import pytest
import warp as wp
from conftest import private_regolith_cache

from regolith_sim.granular import GranularConfig, GranularSolver, TerrainGrid, ToolGeometry
from regolith_sim.granular.contacts import _mark_quiet
from regolith_sim.pile import PileConfig, settled_pile, spawn_pyramid, terrain_height

G_MOON = 1.625
DT = 1.0 / 250.0


def test_kernels_form_one_warp_module_with_the_package_options():
    """The package's kernels and functions, defined in several files, register in one Warp module, so
    they compile together once (one kernel cache entry) under one set of options: a kernel left in
    its file's own module would compile without fast math or with adjoints."""
    import importlib  # noqa: PLC0415
    import pkgutil  # noqa: PLC0415

    import regolith_sim.granular as package  # noqa: PLC0415
    found = []
    for info in pkgutil.iter_modules(package.__path__):
        module = importlib.import_module(f"{package.__name__}.{info.name}")
        found += [v for v in vars(module).values() if isinstance(v, (wp.Kernel, wp.Function))]
    assert len(found) >= 22, found  # 15 kernels and 7 functions when this test was written
    assert {k.module.name for k in found} == {package.__name__}
    options = wp.get_module_options(package)
    assert options["enable_backward"] is False and options["fast_math"] is True


def flat_terrain(z=-0.15, origin=(0.05, -0.45), n=181, cell=0.005) -> TerrainGrid:
    return TerrainGrid(origin=np.array(origin), cell=cell, heights=np.full((n, n), z, np.float32))


def box_sdf(points, lo, hi):
    center, half = (lo + hi) / 2, (hi - lo) / 2
    q = np.abs(points - center) - half
    return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0)


def sdf_grid(sdf_fn, lo, hi, voxel=0.002, pad=0.012) -> ToolGeometry:
    origin = lo - pad
    n = np.ceil((hi + pad - origin) / voxel).astype(int) + 1
    axes = [origin[k] + voxel * np.arange(n[k]) for k in range(3)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), -1)
    return ToolGeometry(origin=origin, voxel=voxel, values=sdf_fn(points).astype(np.float32))


def cup_geometry(inner=0.04, wall=0.005, depth=0.05):
    """An open box in its own frame: floor at z = -depth - wall .. -depth, open towards +z."""
    lo_o, hi_o = np.array([-inner - wall, -inner - wall, -depth - wall]), np.array([inner + wall, inner + wall, 0.0])
    lo_i, hi_i = np.array([-inner, -inner, -depth]), np.array([inner, inner, 0.05])
    return sdf_grid(lambda p: np.maximum(box_sdf(p, lo_o, hi_o), -box_sdf(p, lo_i, hi_i)), lo_o, hi_o), (lo_i, hi_i)


def solver_with(n, terrain=None, tools=None, **config) -> GranularSolver:
    solver = GranularSolver(GranularConfig(particles_per_env=n, **config), 1, [terrain or flat_terrain()])
    solver.set_material(1500.0, 0.9, 0.1)
    solver.set_gravity(G_MOON)
    if tools is not None:
        solver.set_tools(tools)
    return solver


def static_pose(position, quat=(0.0, 0.0, 0.0, 1.0)):
    position = np.asarray(position, dtype=float)
    return [(position, np.asarray(quat, float), np.zeros(3), np.zeros(3), position)]


# ------------------------------------------------------------------------------ friction
@pytest.mark.parametrize("mu, slope_deg", [(0.3, 20.0), (0.3, 30.0), (0.9, 20.0), (0.9, 40.0)])
def test_particle_on_incline_follows_coulomb(mu, slope_deg):
    """A particle on a plane inclined by theta sticks if tan(theta) < mu, else slides with
    a = g (sin(theta) - mu_k cos(theta))."""
    theta = np.radians(slope_deg)
    cell, n = 0.005, 161
    xs = np.arange(n) * cell
    heights = np.tile((-np.tan(theta) * (xs - 0.2)).astype(np.float32), (n, 1))
    solver = solver_with(1, TerrainGrid(np.array([0.0, -0.4]), cell, heights))
    solver.set_material(1500.0, mu, 0.0)
    normal = np.array([np.sin(theta), 0.0, np.cos(theta)])
    start = np.array([0.2, 0.0, 0.0]) + normal * solver.config.radius
    solver.set_state(start[None])
    t = 0.6
    for _ in range(int(t / DT)):
        solver.step(DT)
    travelled = np.linalg.norm(solver.positions()[0, 0] - start)
    mu_k = solver.config.kinetic_friction_ratio * mu
    if np.tan(theta) < mu:
        assert travelled < 1e-5
    else:
        expected = 0.5 * G_MOON * (np.sin(theta) - mu_k * np.cos(theta)) * t ** 2
        assert travelled == pytest.approx(expected, rel=0.05)


@pytest.mark.parametrize("relaxation", [1.0, 1.8])
@pytest.mark.parametrize("mu, tilt_deg, sticks", [(0.3, 10, True), (0.3, 25, False), (0.9, 30, True)])
def test_particle_resting_on_a_fixed_particle(mu, tilt_deg, sticks, relaxation):
    """Particle-particle friction: a particle on a fixed one, the contact normal tilted from vertical.
    Over-relaxation speeds up crowded contacts but must not over-correct a lone one: with 1.8 x the
    full correction static friction would overshoot and the particle creep."""
    solver = solver_with(2, flat_terrain(z=-1.0), relaxation=relaxation)
    solver.set_material(1500.0, mu, 0.0)
    tilt = np.radians(tilt_deg)
    base = np.array([0.5, 0.0, 0.0])
    top = base + 2 * solver.config.radius * np.array([np.sin(tilt), 0.0, np.cos(tilt)])
    solver.set_state(np.array([base, top]))
    inv_mass = solver.inv_mass.numpy()
    inv_mass[0] = 0.0  # fixed
    solver.inv_mass.assign(inv_mass)
    for _ in range(125):
        solver.step(DT)
    moved = np.linalg.norm(solver.positions()[0, 1] - top)
    assert (moved < 1e-5) == sticks


@pytest.mark.parametrize("bond, iterations", [(0.0, 4), (0.5, 4), (0.5, 2), (1.5, 4), (1.5, 2)])
def test_cohesion_pulls_with_its_bond_number_times_the_weight(bond, iterations):
    """Cohesion (a Bond number): a particle hanging 0.1 r below a fixed one feels its weight and,
    within the cohesion range (widened here to 10 r, so the fall stays in it), the pair's pull of
    bond x that weight, whatever the iteration count. It falls at (1 - bond) g, the analytic distance
    after 0.2 s within 3%, or, with bond > 1, hangs on."""
    solver = solver_with(2, flat_terrain(z=-1.0), cohesion_range=10.0, iterations=iterations)
    solver.set_material(1500.0, 0.9, bond)
    r = solver.config.radius
    fixed = np.array([0.5, 0.0, 0.0])
    below = fixed - np.array([0.0, 0.0, 2.1 * r])
    solver.set_state(np.array([fixed, below]))
    inv_mass = solver.inv_mass.numpy()
    inv_mass[0] = 0.0
    solver.inv_mass.assign(inv_mass)
    steps = 50
    for _ in range(steps):
        solver.step(DT)
    fallen = below[2] - solver.positions()[0, 1, 2]
    if bond > 1.0:
        assert abs(fallen) < 0.1 * r  # held (against the fixed one: 0.1 r up at most)
    else:
        expected = 0.5 * (1.0 - bond) * G_MOON * (steps * DT) ** 2
        assert expected < 9.9 * r  # still within the range
        assert fallen == pytest.approx(expected, rel=0.03)


def test_a_slowly_starting_slide_is_not_put_to_sleep():
    """At 3 substeps x 2 iterations the particle above, on a 25 deg contact with mu 0.3, gains less
    than the sleep speed in its first substep: put back at once (sleep_substeps 1) it never slides,
    while a few slow substeps in a row before sleeping let it start."""
    def moved(sleep_substeps):
        solver = solver_with(2, flat_terrain(z=-1.0), substeps=3, iterations=2, sleep_substeps=sleep_substeps)
        solver.set_material(1500.0, 0.3, 0.0)
        tilt = np.radians(25)
        base = np.array([0.5, 0.0, 0.0])
        top = base + 2 * solver.config.radius * np.array([np.sin(tilt), 0.0, np.cos(tilt)])
        solver.set_state(np.array([base, top]))
        inv_mass = solver.inv_mass.numpy()
        inv_mass[0] = 0.0
        solver.inv_mass.assign(inv_mass)
        for _ in range(125):
            solver.step(DT)
        return np.linalg.norm(solver.positions()[0, 1] - top)

    assert moved(1) < 1e-5                                       # the old rule: stuck
    assert moved(GranularConfig.sleep_substeps) > 10 * GranularConfig.radius   # slid off the fixed one


# ------------------------------------------------------------------------------ piles
def flank_angle(positions, center=(0.5, 0.0), ground=-0.15, band=0.02, bin_width=0.008):
    """Slope of the pile's flanks along x (a slice |y - cy| < band), fitted between 20% and 80% of
    the height: the angle of repose in degrees."""
    z = positions[:, 2] - ground
    sel = np.abs(positions[:, 1] - center[1]) < band
    xs, zs = np.abs(positions[sel, 0] - center[0]), z[sel]
    height = np.percentile(z, 99.5)
    profile = []
    for a in np.arange(0.0, xs.max(), bin_width):
        m = (xs >= a) & (xs < a + bin_width)
        if m.sum() > 2:
            profile.append((a + bin_width / 2, zs[m].max()))
    profile = np.array(profile)
    m = (profile[:, 1] > 0.2 * height) & (profile[:, 1] < 0.8 * height)
    slope = -np.polyfit(profile[m, 0], profile[m, 1], 1)[0]
    return np.degrees(np.arctan(slope))


@pytest.fixture(scope="module")
def pile_cache(tmp_path_factory):
    yield from private_regolith_cache(tmp_path_factory)


N_PILE = 1000


def test_angle_of_repose_grows_with_friction(pile_cache):
    """Mean flank angle of three piles per friction: one small pile's avalanches make its angle
    chaotic (at the default settings on one CPU, seeds 0-3 gave 25, 28, 26 and 20 degrees at
    mu = 0.9; benchmarks/bench_solver_settings.py), the mean of three is steadier."""
    angles = {}
    for mu in (0.3, 0.9):
        angles[mu] = float(np.mean([flank_angle(settled_pile(PileConfig(friction=mu, aspect=2.0),
                                                             GranularConfig(particles_per_env=N_PILE),
                                                             flat_terrain(), DT, seed=seed)[0])
                                    for seed in (0, 1, 2)]))
    assert angles[0.9] > angles[0.3] + 5.0, angles
    assert 22.0 < angles[0.9] < 50.0, angles  # dry granular media: about 25-45 degrees


def test_settled_pile_stays_at_rest(pile_cache):
    granular = GranularConfig(particles_per_env=N_PILE)
    terrain = flat_terrain()
    positions, velocities, info = settled_pile(PileConfig(), granular, terrain, DT, seed=1)
    assert info["rest"]["speed"][0] < PileConfig().rest_speed
    solver = solver_with(N_PILE, terrain)
    solver.set_state(positions, velocities)
    for _ in range(int(10.0 / DT)):
        solver.step(DT)
    drift = np.linalg.norm(solver.positions()[0] - positions, axis=1)
    speed = np.linalg.norm(solver.velocities()[0], axis=1)
    assert np.median(drift) < 1e-4  # m
    # a few surface grains may settle a little further: 1000-particle piles of seeds 0-3 (4214792,
    # 16 slow substeps before sleeping), 0.06-0.55 r at the 99th percentile; the farthest grain
    # 0.4-3.3 r, one rolling off the surface (seed 0)
    assert np.percentile(drift, 99) < 0.75 * granular.radius
    assert np.percentile(speed, 99) < 2e-3  # m/s
    # no particle sank into the ground, before or after
    for p in (positions, solver.positions()[0]):
        assert np.all(p[:, 2] - terrain_height(terrain, p[:, 0], p[:, 1]) > 0.5 * granular.radius)


def test_pile_spawn_is_the_papers_pyramid():
    """n particles on a lattice filling a square pyramid (no two closer than the lattice spacing
    allows), above the terrain, with velocities U(-0.5, 0.5) in x and y and U(-0.5, 0) in z."""
    config, n, r = PileConfig(), 4000, 0.004
    terrain = flat_terrain()
    positions, velocities = spawn_pyramid(config, n, r, terrain, np.random.default_rng(0))
    assert positions.shape == velocities.shape == (n, 3)
    gap = positions[:, 2] - terrain_height(terrain, positions[:, 0], positions[:, 1])
    assert gap.min() >= r + config.drop_gap - 1e-9
    nearest = min(np.sort(np.linalg.norm(positions[k:k + 500, None] - positions[None], axis=2), axis=1)[:, 1].min()
                  for k in range(0, n, 500))
    assert nearest > (config.lattice_spacing - 0.15) * r  # a lattice, jittered by 0.05 r sideways
    # a pyramid: the layers narrow upwards
    z = np.round((positions[:, 2] - positions[:, 2].min()) / (config.lattice_spacing * r)).astype(int)
    widths = [np.ptp(positions[z == k, 0]) for k in range(0, z.max(), max(z.max() // 4, 1))]
    assert all(a > b for a, b in zip(widths, widths[1:])), widths
    for axis, (low, high) in enumerate([(-0.5, 0.5), (-0.5, 0.5), (-0.5, 0.0)]):
        v = velocities[:, axis]
        assert low <= v.min() and v.max() <= high
        assert v.mean() == pytest.approx((low + high) / 2, abs=0.02)
        assert v.std() == pytest.approx((high - low) / np.sqrt(12), rel=0.05)  # uniform


def test_settled_pile_is_cached_and_restored(pile_cache):
    granular = GranularConfig(particles_per_env=300)
    a = settled_pile(PileConfig(), granular, flat_terrain(), DT, seed=3)
    b = settled_pile(PileConfig(), granular, flat_terrain(), DT, seed=3)
    assert not a[2]["cached"] and b[2]["cached"]
    np.testing.assert_array_equal(a[0], b[0])
    other = settled_pile(PileConfig(friction=0.5), granular, flat_terrain(), DT, seed=3)
    assert other[2]["key"] != a[2]["key"]


# ------------------------------------------------------------------------------ two-way coupling
def fill_cup(inner_lo, inner_hi, n, radius, origin):
    spacing = 2.1 * radius
    axes = [np.arange(inner_lo[k] + radius * 1.05, inner_hi[k] - radius, spacing) for k in range(2)]
    zs = np.arange(inner_lo[2] + radius * 1.05, 0.0, spacing)
    points = np.array([(x, y, z) for z in zs for x in axes[0] for y in axes[1]])[:n]
    assert len(points) == n
    return points + origin


# both kinds of neighbour lists: the CPU's default (a fixed skin) and CUDA's (adaptive skins)
LISTS = ["auto", "adaptive"]


@pytest.mark.parametrize("lists", LISTS)
def test_held_scoop_feels_the_weight_of_its_contents(lists):
    geometry, (lo_i, hi_i) = cup_geometry()
    n = 400
    solver = solver_with(n, tools=[geometry], neighbor_rebuild=lists)
    center = np.array([0.5, 0.0, 0.1])
    solver.set_state(fill_cup(lo_i, hi_i, n, solver.config.radius, center))
    pose = static_pose(center)
    forces = np.array([solver.step(DT, pose)[0][0] for _ in range(int(2.5 / DT))])
    weight = n * solver.particle_mass[0] * G_MOON
    mean = forces[-250:].mean(axis=0)
    assert mean[2] == pytest.approx(-weight, rel=0.03)
    assert np.hypot(mean[0], mean[1]) < 0.02 * weight


def test_scoop_resistance_grows_with_depth(pile_cache):
    """A plate pushed down into a granular bed at constant speed meets a growing resistance."""
    radius = 0.004
    bed_terrain = flat_terrain(z=-0.15, origin=(0.42, -0.08), n=33)  # a 0.16 m walled bin
    n = 2400
    spacing = 2.1 * radius
    grid = np.arange(0.42 + radius, 0.58 - radius, spacing)
    layers = np.arange(-0.15 + radius * 1.05, 0.0, spacing)
    points = np.array([(x, y - 0.5, z) for z in layers for x in grid for y in grid])[:n]
    solver = solver_with(n, bed_terrain)
    solver.set_state(points)
    for _ in range(int(1.0 / DT)):
        solver.step(DT)
    surface = np.percentile(solver.positions()[0][:, 2], 95)
    plate_lo, plate_hi = np.array([-0.03, -0.03, -0.005]), np.array([0.03, 0.03, 0.005])
    solver.set_tools([sdf_grid(lambda p: box_sdf(p, plate_lo, plate_hi), plate_lo, plate_hi)])
    speed = 0.05
    z = surface + 0.02
    depth_force = []
    while z > surface - 0.04:
        position = np.array([0.5, 0.0, z])
        pose = [(position, np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, 0.0, -speed]), np.zeros(3), position)]
        force, _ = solver.step(DT, pose)
        z -= speed * DT
        depth_force.append((surface - (z + 0.005), force[0][2]))
    depth_force = np.array(depth_force)

    def mean_force(d0, d1):
        m = (depth_force[:, 0] > d0) & (depth_force[:, 0] < d1)
        return depth_force[m, 1].mean()

    shallow, middle, deep = mean_force(0.0, 0.01), mean_force(0.01, 0.02), mean_force(0.02, 0.03)
    assert 0 < shallow < middle < deep, (shallow, middle, deep)


@pytest.mark.parametrize("lists", LISTS)
@pytest.mark.parametrize("speed", [0.3, 1.0])
def test_no_particle_passes_through_tool_walls_or_terrain(speed, lists):
    """Sweep a thin-walled cup through a particle layer: no particle centre ever enters the wall
    material or the ground."""
    geometry, _ = cup_geometry(inner=0.03, wall=0.003, depth=0.03)
    radius = 0.004
    n = 900
    grid = np.arange(-0.12, 0.12, 2.1 * radius)
    points = np.array([(0.5 + x, y, -0.15 + radius + k * 2.1 * radius)
                       for k in range(3) for x in grid for y in grid[:12]])[:n]
    terrain = flat_terrain()
    solver = solver_with(n, terrain, tools=[geometry], neighbor_rebuild=lists)
    solver.set_state(points)
    x_tool = 0.5 - 0.2
    tool_z = -0.15 + 0.03
    while x_tool < 0.5 + 0.2:
        position = np.array([x_tool, 0.0, tool_z])
        pose = [(position, np.array([0.0, 0.0, 0.0, 1.0]), np.array([speed, 0.0, 0.0]), np.zeros(3), position)]
        solver.step(DT, pose)
        x_tool += speed * DT
        p = solver.positions()[0]
        local = p - (position + np.array([speed * DT, 0.0, 0.0]))
        d = sample_grid(geometry, local)
        assert d.min() > 0.0, f"a particle centre is inside the wall (sdf {d.min():.4f} m) at x={x_tool:.3f}"
        ground = terrain_height(terrain, p[:, 0], p[:, 1])
        assert np.min(p[:, 2] - ground) > 0.25 * radius


def sample_grid(geometry: ToolGeometry, points):
    """Trilinear sample of an SDF grid (outside the grid: +inf)."""
    u = (points - geometry.origin) / geometry.voxel
    shape = np.array(geometry.values.shape)
    inside = np.all((u >= 0) & (u <= shape - 1), axis=1)
    out = np.full(len(points), np.inf)
    ui = u[inside]
    i0 = np.minimum(np.floor(ui).astype(int), shape - 2)
    f = ui - i0
    v = geometry.values
    acc = np.zeros(len(ui))
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                w = ((f[:, 0] if dx else 1 - f[:, 0]) * (f[:, 1] if dy else 1 - f[:, 1])
                     * (f[:, 2] if dz else 1 - f[:, 2]))
                acc += w * v[i0[:, 0] + dx, i0[:, 1] + dy, i0[:, 2] + dz]
    out[inside] = acc
    return out


def expected_quiet(solver) -> np.ndarray:
    """GranularConfig.skip_quiet's rule in numpy: asleep, and so is every listed neighbour."""
    n = solver.num_envs * solver.n_per_env
    asleep = solver.slow_substeps.numpy() >= solver.config.sleep_substeps
    neighbors, own, extra = solver.neighbors.numpy(), solver.neighbor_count.numpy(), solver.extra_count.numpy()
    quiet = asleep.copy()
    for i in np.flatnonzero(asleep):
        slots = list(range(own[i])) + [solver.config.max_neighbors + k
                                       for k in range(min(extra[i], solver.extra_slots))]
        quiet[i] = all(asleep[neighbors[slot * n + i]] for slot in slots)
    return quiet


@pytest.mark.parametrize("lists", LISTS)
def test_quiet_particles_are_skipped_and_the_pile_rests_as_before(pile_cache, lists):
    """A settled pile with skip_quiet: most particles are quiet (asleep among sleeping neighbours)
    and skipped, the marks follow the rule, and the pile rests as it does with every particle
    solved: as many asleep, the same positions to a small fraction of a radius."""
    terrain = flat_terrain()
    # settled with skipping, on either device (on CUDA it is off by default)
    positions, velocities, _ = settled_pile(PileConfig(), GranularConfig(particles_per_env=N_PILE, skip_quiet=True),
                                            terrain, DT, seed=1)
    runs = {}
    for skip in (True, False):
        solver = solver_with(N_PILE, terrain, neighbor_rebuild=lists, skip_quiet=skip)
        solver.set_state(positions, velocities)
        for _ in range(100):
            solver.step(DT)
        runs[skip] = solver
    skipping, solving = runs[True], runs[False]
    assert skipping.skip_quiet and not solving.skip_quiet
    assert solver_with(8).skip_quiet == (not solving.device.is_cuda)  # the default: on the CPU only
    assert not solving.quiet.numpy().any()
    quiet = skipping.quiet.numpy().astype(bool)
    assert quiet.mean() > 0.5, quiet.mean()
    # the last substep's marks, against the rule applied to the state that substep started from
    # (a quiet particle ends it as it began: asleep, where it was)
    skipping.quiet.zero_()
    wp.launch(_mark_quiet, N_PILE, [skipping.neighbors, skipping.neighbor_count, skipping.extra_count,
                                    skipping.config.max_neighbors, skipping.extra_slots, skipping.slow_substeps,
                                    skipping.config.sleep_substeps, skipping.quiet], device=skipping.device)
    np.testing.assert_array_equal(skipping.quiet.numpy().astype(bool), expected_quiet(skipping))
    asleep = [(s.slow_substeps.numpy() >= s.config.sleep_substeps).mean() for s in (skipping, solving)]
    assert abs(asleep[0] - asleep[1]) < 0.02, asleep
    apart = np.linalg.norm(skipping.positions() - solving.positions(), axis=-1)
    radius = GranularConfig.radius
    # (CPU: 0.003 and 0.015 radius)
    assert np.percentile(apart, 99) < 0.02 * radius and apart.max() < 0.1 * radius, \
        (np.percentile(apart, 99), apart.max())


@pytest.mark.parametrize("lists", LISTS)
def test_a_tool_digs_into_a_quiet_pile(pile_cache, lists):
    """A cup swept at 1 m/s through a pile at rest, whose particles are mostly quiet (skipped):
    it wakes what it touches and no particle centre enters its walls or the ground."""
    terrain = flat_terrain()
    positions, velocities, _ = settled_pile(PileConfig(), GranularConfig(particles_per_env=N_PILE, skip_quiet=True),
                                            terrain, DT, seed=1)
    geometry, _ = cup_geometry(inner=0.02, wall=0.003, depth=0.02)
    solver = solver_with(N_PILE, terrain, tools=[geometry], neighbor_rebuild=lists, skip_quiet=True)
    solver.set_state(positions, velocities)
    speed, tool_z = 1.0, float(np.percentile(positions[:, 2], 60))
    x_tool = float(positions[:, 0].min()) - 0.03
    park = np.array([x_tool, 0.0, tool_z])
    for _ in range(40):  # the pile goes quiet around the parked cup
        solver.step(DT, [(park, np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3), park)])
    assert solver.quiet.numpy().mean() > 0.5
    radius = solver.config.radius
    while x_tool < positions[:, 0].max():
        position = np.array([x_tool, 0.0, tool_z])
        solver.step(DT, [(position, np.array([0.0, 0.0, 0.0, 1.0]), np.array([speed, 0.0, 0.0]), np.zeros(3),
                          position)])
        x_tool += speed * DT
        p = solver.positions()[0]
        d = sample_grid(geometry, p - (position + np.array([speed * DT, 0.0, 0.0])))
        assert d.min() > 0.0, f"a particle centre is inside the wall (sdf {d.min():.4f} m) at x={x_tool:.3f}"
        assert np.min(p[:, 2] - terrain_height(terrain, p[:, 0], p[:, 1])) > 0.25 * radius
    moved = np.linalg.norm(solver.positions()[0] - positions, axis=1)
    assert (moved > 2 * radius).sum() > 20  # the cup dug through, not past, the pile


# ------------------------------------------------------------------------------ conservation
def gas(n, radius, rng):
    """n non-overlapping particles on a jittered lattice (a dense gas around (0.5, 0, 0.3))."""
    side = int(np.ceil(n ** (1 / 3)))
    grid = np.arange(side) * 2.3 * radius
    points = np.array([(x, y, z) for x in grid for y in grid for z in grid])[:n]
    return points - points.mean(axis=0) + np.array([0.5, 0.0, 0.3]) + rng.uniform(-0.1, 0.1, (n, 3)) * radius


@pytest.mark.parametrize("lists", LISTS)
def test_free_particles_conserve_momentum(lists):
    """Without gravity and away from walls, particle-particle contacts exchange equal and opposite
    impulses: total momentum is constant (float32 round-off only). With adaptive lists this needs
    every list to be symmetric (a pair in one particle's list only would push one way)."""
    rng = np.random.default_rng(4)
    n = 512
    solver = solver_with(n, flat_terrain(z=-5.0), neighbor_rebuild=lists)
    solver.set_gravity(0.0)
    positions = gas(n, solver.config.radius, rng)
    velocities = rng.normal(0.0, 0.2, (n, 3))
    velocities -= velocities.mean(axis=0) - np.array([0.05, -0.02, 0.01])
    solver.set_state(positions, velocities)
    m = solver.particle_mass[0]
    p0 = m * solver.velocities()[0].sum(axis=0)
    contacts = 0
    for _ in range(50):
        solver.step(DT)
        contacts += int(solver.counts_prev.numpy().sum())
    p1 = m * solver.velocities()[0].sum(axis=0)
    assert contacts > 1000  # the particles did collide
    np.testing.assert_allclose(p1, p0, atol=1e-5 * m * n)


@pytest.mark.parametrize("lists", LISTS)
def test_momentum_changes_by_the_weight_impulse(lists):
    """With gravity: the momentum changes by exactly the weight's impulse while no wall is touched
    (particle-particle contacts cancel pairwise)."""
    rng = np.random.default_rng(5)
    n = 512
    solver = solver_with(n, flat_terrain(z=-5.0), neighbor_rebuild=lists)
    positions = gas(n, solver.config.radius, rng)
    # a common drift keeps every particle too fast to sleep (sleeping is not momentum-conserving)
    solver.set_state(positions, rng.normal(0.0, 0.1, (n, 3)) + np.array([0.5, 0.0, 0.0]))
    m = solver.particle_mass[0]
    p0 = m * solver.velocities()[0].sum(axis=0)
    steps = 50
    for _ in range(steps):
        solver.step(DT)
    p1 = m * solver.velocities()[0].sum(axis=0)
    np.testing.assert_allclose(p1 - p0, [0.0, 0.0, -n * m * G_MOON * steps * DT], atol=1e-4 * n * m)


@pytest.mark.parametrize("lists", LISTS)
def test_momentum_in_a_held_cup_changes_by_the_weight_and_the_walls_impulses(lists):
    """Closed in by walls that report their impulses: particles thrown about in a held cup (walls,
    floor, friction) change their momentum by the weight's impulse minus what the cup felt, the
    coupling's bookkeeping in every direction (sleeping off: it is not momentum-conserving)."""
    geometry, (lo_i, hi_i) = cup_geometry()
    n = 300
    solver = solver_with(n, tools=[geometry], neighbor_rebuild=lists, sleep_threshold=0.0)
    center = np.array([0.5, 0.0, 0.1])
    rng = np.random.default_rng(9)
    solver.set_state(fill_cup(lo_i, hi_i, n, solver.config.radius, center), rng.normal(0.0, 0.15, (n, 3)))
    m = solver.particle_mass[0]
    p0 = m * solver.velocities()[0].sum(axis=0)
    steps = 125
    cup_impulse = np.zeros(3)
    for _ in range(steps):
        force, _ = solver.step(DT, static_pose(center))
        cup_impulse += force[0] * DT
    p1 = m * solver.velocities()[0].sum(axis=0)
    weight_impulse = np.array([0.0, 0.0, -n * m * G_MOON * steps * DT])
    assert np.linalg.norm(cup_impulse) > 0.5 * np.linalg.norm(weight_impulse)  # the walls did work
    assert np.abs(cup_impulse[:2]).max() > 0.01 * np.linalg.norm(p0 - weight_impulse)  # sideways too
    np.testing.assert_allclose(p1 - p0, weight_impulse - cup_impulse, atol=1e-3 * np.linalg.norm(weight_impulse))


@pytest.mark.parametrize("lists", LISTS)
def test_same_inputs_same_trajectory_on_cpu(lists):
    def run():
        rng = np.random.default_rng(6)
        solver = solver_with(500, neighbor_rebuild=lists)
        solver.set_state(np.array([0.5, 0.0, -0.1]) + rng.uniform(-0.03, 0.03, (500, 3)), rng.normal(0, 0.2, (500, 3)))
        for _ in range(40):
            solver.step(DT)
        return solver.positions()

    np.testing.assert_array_equal(run(), run())


def test_cell_grid_size_changes_nothing_but_speed():
    """A smaller (periodic) cell grid lets distant points share cells: more candidates, which the
    distance test drops, so the same contacts in the same order. Here two groups 0.82 m apart, one
    period of a 64-cell grid of 12.8 mm cells, fall onto the same cells. (Storage in cell order
    would follow the grid's own numbering, which the grid size changes: off here.)"""
    def run(dim):
        rng = np.random.default_rng(8)
        terrain = flat_terrain(z=-0.3, origin=(-0.1, -0.45), n=281)
        solver = solver_with(600, terrain, hash_grid_dim=dim, spatial_sort=False)
        blob = np.array([0.2, 0.0, -0.2]) + rng.uniform(-0.03, 0.03, (600, 3))
        blob[300:, 0] += 64 * 3.2 * solver.config.radius
        solver.set_state(blob, rng.normal(0, 0.2, (600, 3)))
        for _ in range(30):
            solver.step(DT)
        return solver.positions()

    np.testing.assert_array_equal(run(128), run(64))


@pytest.mark.parametrize("lists", LISTS)
def test_spatial_sort_moves_storage_not_particles(lists):
    """Stored in cell order, particles keep the indices set_state() gave them: the same trajectories
    as unsorted storage up to the rounding of sums taken in another order (a mix-up of indices would
    be centimetres off), per environment too, and set_env_state() restores one environment's order."""
    rng = np.random.default_rng(9)
    n = 400
    blobs = [np.array([0.5, 0.0, -0.1]) + rng.uniform(-0.03, 0.03, (n, 3)) for _ in range(2)]
    speeds = rng.normal(0, 0.2, (2, n, 3))

    def run(sort):
        config = GranularConfig(particles_per_env=n, neighbor_rebuild=lists, spatial_sort=sort)
        solver = GranularSolver(config, 2, [flat_terrain()] * 2)
        solver.set_material(1500.0, 0.9, 0.1)
        solver.set_gravity(G_MOON)
        solver.set_state(np.stack(blobs), speeds)
        for _ in range(10):
            solver.step(DT)
        return solver

    unsorted, sorted_ = run(False), run(True)
    slots = sorted_.particle_id.numpy()
    assert not np.array_equal(slots, np.arange(2 * n))  # storage did move
    assert np.array_equal(np.sort(slots[:n]), np.arange(n)) and np.array_equal(np.sort(slots[n:]), np.arange(n, 2 * n))
    # (a colliding gas grows rounding differences: after 10 steps up to 1e-6 m and, for a few
    # particles, 2e-3 m/s; swapped particles would be ~1 cm and ~0.2 m/s off)
    np.testing.assert_allclose(sorted_.positions(), unsorted.positions(), atol=1e-4)
    np.testing.assert_allclose(sorted_.velocities(), unsorted.velocities(), atol=2e-2)
    for env in range(2):
        np.testing.assert_array_equal(sorted_.env_positions(env), sorted_.positions()[env])
        np.testing.assert_array_equal(sorted_.env_velocities(env), sorted_.velocities()[env])
    kept = sorted_.env_positions(0)
    sorted_.set_env_state(1, blobs[1])
    np.testing.assert_array_equal(sorted_.env_positions(1), blobs[1].astype(np.float32))
    np.testing.assert_array_equal(sorted_.env_positions(0), kept)
    np.testing.assert_array_equal(sorted_.particle_id.numpy()[n:], np.arange(n, 2 * n))


def test_count_fast_follows_particles_through_storage_sorts():
    """count_fast (the dust metric's count, on the device) against numpy on the velocities read back
    by particle index: the particles faster than a speed now and at any call since clear_fast,
    each counted once although the sorts move them between storage slots; per environment."""
    rng = np.random.default_rng(11)
    n = 400
    blobs = [np.array([0.5, 0.0, -0.1]) + rng.uniform(-0.03, 0.03, (n, 3)) for _ in range(2)]
    solver = GranularSolver(GranularConfig(particles_per_env=n, neighbor_rebuild="adaptive"), 2,
                            [flat_terrain()] * 2)
    solver.set_material(1500.0, 0.9, 0.1)
    solver.set_gravity(G_MOON)
    solver.set_state(np.stack(blobs), rng.normal(0, 0.2, (2, n, 3)))
    speed = 0.4
    ever = np.zeros((2, n), dtype=bool)
    for step in range(12):
        solver.step(DT)
        if step == 6:
            solver.clear_fast(1)
            ever[1] = False
        envs = [[0, 1], [1], [1, 0]][step % 3]  # one call for several, in any order, or for one
        expected_now = []
        for env in envs:
            fast = np.linalg.norm(solver.env_velocities(env), axis=1) > speed
            ever[env] |= fast
            expected_now.append(fast.sum())
        now, so_far = solver.count_fast(envs, speed)
        np.testing.assert_array_equal(now, expected_now)
        np.testing.assert_array_equal(so_far, ever[envs].sum(axis=1))
    assert not np.array_equal(solver.particle_id.numpy(), np.arange(2 * n))  # storage did move
    for bad in ([2], [-1], [0, 0]):
        with pytest.raises(ValueError, match="distinct environments"):
            solver.count_fast(bad, speed)
    now = (np.linalg.norm(solver.env_velocities(0), axis=1) > speed).sum()
    assert 0 < now < ever[0].sum() < n  # the test means something: some slowed down, some never fast


@pytest.mark.parametrize("lists", LISTS)
def test_environments_do_not_interact(lists):
    """Two environments with overlapping particles: environment 0 evolves exactly as it does beside a
    distant environment 1 (same grid, same code path), and as it does alone."""
    rng = np.random.default_rng(7)
    n = 300
    positions = np.array([0.5, 0.0, -0.1]) + rng.uniform(-0.02, 0.02, (n, 3))
    overlapping = positions + rng.uniform(-0.005, 0.005, (n, 3))

    def first_env(*others):
        config = GranularConfig(particles_per_env=n, neighbor_rebuild=lists)
        solver = GranularSolver(config, 1 + len(others), [flat_terrain()] * (1 + len(others)))
        solver.set_material(1500.0, 0.9, 0.1)
        solver.set_gravity(G_MOON)
        solver.set_state(np.stack([positions, *others]))
        for _ in range(25):
            solver.step(DT)
        return solver.positions()[0]

    beside = first_env(overlapping)
    np.testing.assert_array_equal(beside, first_env(positions + np.array([0.0, 0.3, 0.0])))
    # environments have cells of their own: alone, it lists the same neighbours in the same order
    np.testing.assert_array_equal(beside, first_env())


def adaptive_list_rule(solver, x, v, tool_at, tool_velocity, geometry):
    """The pairs one-step adaptive lists must and must not hold for state (x, v) and a tool
    translating from tool_at, by brute force: i lists j exactly when |xi - xj| < interaction +
    floor + factor dt (the pair's closing speed + the tool's surface speed for each of them near the
    tool). Returns (must, must_not, near the tool), (n, n) masks by particle index."""
    cfg, r = solver.config, solver.config.radius
    x, v = np.asarray(x, np.float32).astype(np.float64), np.asarray(v, np.float32).astype(np.float64)
    base = 2.0 * r + cfg.cohesion_range * r + cfg.adaptive_skin_floor * r
    speed_dt = cfg.adaptive_speed_factor * DT
    half = 0.5 * geometry.voxel * (np.array(geometry.values.shape) - 1)
    center, bound = tool_at + geometry.origin + half, np.linalg.norm(half)
    tool_speed = np.linalg.norm(tool_velocity)
    near = np.linalg.norm(x - center, axis=1) < bound + 4.0 * base + speed_dt * tool_speed
    t = np.where(near, tool_speed, 0.0)
    offset = x[:, None] - x[None]
    d = np.linalg.norm(offset, axis=2)
    np.fill_diagonal(d, np.inf)
    closing = np.maximum(-np.einsum("ijk,ijk->ij", v[:, None] - v[None], offset) / d, 0.0)
    limit = base + speed_dt * (closing + t[:, None] + t[None])
    margin = 1e-5 * limit  # float32 against float64 at the boundary
    return d < limit - margin, d > limit + margin, near


def listed_pairs(solver):
    """(n, n) counts: how often particle i's list holds particle j. Lists hold storage slots (in cell
    order after a build's spatial sort): particle_id names them. Checks that extra slots are sorted."""
    cfg, n = solver.config, solver.num_envs * solver.n_per_env
    lists = solver.neighbors.numpy().reshape(-1, n)
    own, extra = solver.neighbor_count.numpy(), solver.extra_count.numpy()
    particle = solver.particle_id.numpy()
    assert solver.lost_neighbors() == 0 and extra.max() <= solver.extra_slots
    listed = np.zeros((n, n), dtype=int)
    for slot in range(n):
        extras = lists[cfg.max_neighbors:cfg.max_neighbors + extra[slot], slot]
        assert np.all(np.diff(extras) > 0)  # sorted: the same lists whatever order a GPU's atomics ran in
        np.add.at(listed[particle[slot]], particle[np.concatenate([lists[:own[slot], slot], extras])], 1)
    return listed


def test_adaptive_lists_hold_every_pair_their_skins_need():
    """Adaptive lists against a brute-force pair search: particle i lists j exactly when the rule
    says (adaptive_list_rule), once, and then j lists i. Resting, slow, fast and tool-side particles
    mix, so the faster partner often has to enter pairs into the slower one's list."""
    rng = np.random.default_rng(11)
    n = 1500
    geometry, _ = cup_geometry(inner=0.02, wall=0.003, depth=0.02)
    solver = solver_with(n, flat_terrain(z=-5.0), tools=[geometry], neighbor_rebuild="adaptive")
    positions = gas(n, solver.config.radius, rng)
    velocities = np.zeros((n, 3))
    moving = rng.random(n) < 0.5
    velocities[moving] = rng.normal(0.0, 0.4, (moving.sum(), 3)) * rng.random((moving.sum(), 1)) ** 2
    tool_at = positions.mean(axis=0) + np.array([0.13, 0.0, 0.0])  # its reach covers part of the gas
    tool_velocity = np.array([0.0, 0.6, 0.0])
    solver.set_state(positions, velocities)
    solver.set_gravity(0.0)
    # the lists of a step are built from the state at its start: the state just set
    solver.step(DT, [(tool_at, np.array([0.0, 0.0, 0.0, 1.0]), tool_velocity, np.zeros(3), tool_at)])
    must, must_not, near = adaptive_list_rule(solver, positions, velocities, tool_at, tool_velocity, geometry)
    assert 20 < near.sum() < n - 20
    listed = listed_pairs(solver)
    assert listed.max() == 1  # no pair twice
    assert np.all(listed[must] == 1), "a pair within its skin is missing"
    assert not np.any(listed[must_not]), "a pair beyond its skin is listed"
    assert np.array_equal(listed, listed.T)
    assert solver.extra_count.numpy().sum() > 50  # the case of interest happened


def test_resting_particles_keep_lists_that_hold_every_pair_they_need(pile_cache):
    """keep_resting_lists: at the builds of a dig into a pile at rest, most particles keep the lists
    they had, and yet every list holds every pair the rule asks for (a kept list may hold more:
    pairs its skin needed when it was built), both ways, once; and no contact goes unlisted."""
    terrain = flat_terrain()
    positions, velocities, _ = settled_pile(PileConfig(), GranularConfig(particles_per_env=N_PILE), terrain, DT,
                                            seed=1)
    geometry, _ = cup_geometry(inner=0.02, wall=0.003, depth=0.02)
    solver = solver_with(N_PILE, terrain, tools=[geometry], neighbor_rebuild="adaptive")
    assert solver.config.keep_resting_lists
    solver.set_state(positions, velocities)
    quat = np.array([0.0, 0.0, 0.0, 1.0])
    tool_z = float(np.percentile(positions[:, 2], 60))
    start = np.array([float(positions[:, 0].min()) - 0.03, 0.0, tool_z])
    for _ in range(40):  # the pile goes to sleep around the parked cup
        solver.step(DT, [(start, quat, np.zeros(3), np.zeros(3), start)])
    velocity = np.array([0.6, 0.0, 0.0])
    kept, unlisted, extra_entered = [], 0, 0
    for k in range(40):
        tool_at = start + velocity * DT * k
        x, v = solver.positions()[0], solver.velocities()[0]  # what this step's build sees
        solver.step(DT, [(tool_at, quat, velocity, np.zeros(3), tool_at)])
        keep = solver.keep.numpy().astype(bool)
        kept.append(keep.mean())
        must, _, near = adaptive_list_rule(solver, x, v, tool_at, velocity, geometry)
        listed = listed_pairs(solver)
        assert listed.max() == 1  # no pair twice
        missing = must & (listed == 0)
        assert not missing.any(), f"step {k}: {missing.sum()} pairs within their skins missing"
        assert np.array_equal(listed[must], listed.T[must])
        keeper = np.zeros(N_PILE, dtype=bool)
        keeper[solver.particle_id.numpy()] = keep  # by particle index, from storage slots
        assert not np.any(keeper & near)  # near the tool, lists are built anew
        extra_entered += int(solver.extra_count.numpy()[keep].sum())
        unlisted += solver.unlisted_contacts()
    kept = np.array(kept)
    # every sort_every-th build sorts storage and builds every list anew
    assert np.sum(kept == 0.0) == len(kept) // solver.config.sort_every, kept
    assert np.median(kept) > 0.5, kept
    assert extra_entered > 0  # moving particles entered themselves into kept lists
    assert unlisted == 0


def gas_swept_by_a_cup(tool_speed, steps=60, **config):
    """A dense gas (particles 0.3 m/s apart on average) that a cup sweeps through: (unlisted contacts
    after each step, the solver)."""
    rng = np.random.default_rng(11)
    n = 1500
    geometry, _ = cup_geometry(inner=0.02, wall=0.003, depth=0.02)
    solver = solver_with(n, flat_terrain(z=-5.0), tools=[geometry], neighbor_rebuild="adaptive", **config)
    positions = gas(n, solver.config.radius, rng)
    solver.set_state(positions, rng.normal(0.0, 0.3, (n, 3)))
    solver.set_gravity(0.0)
    start, velocity = positions.mean(axis=0) + np.array([0.0, -0.1, 0.0]), np.array([0.0, tool_speed, 0.0])
    unlisted = []
    for k in range(steps):
        p = start + velocity * DT * k
        solver.step(DT, [(p, np.array([0.0, 0.0, 0.0, 1.0]), velocity, np.zeros(3), p)])
        unlisted.append(solver.unlisted_contacts())
    return np.array(unlisted), solver


@pytest.mark.parametrize("tool_speed", [0.25, 0.6])
@pytest.mark.parametrize("list_steps", [1, 2])
def test_adaptive_lists_see_the_contacts_until_the_next_build(list_steps, tool_speed):
    """Between builds, the contacts the solver solves must be in the lists built before: after every
    step, no (or almost no) pair within contact reach is missing from them. Lists that serve two
    steps do so at the slower tool speed; at the faster one they must be rebuilt every step (the
    tool's part of the skin would outgrow the fixed skin)."""
    unlisted, solver = gas_swept_by_a_cup(tool_speed, neighbor_steps=list_steps)
    assert solver.lost_neighbors() == 0
    assert unlisted.sum() <= 2, unlisted
    two_step = list_steps == 2 and tool_speed < 0.3
    assert solver.neighbor_builds == (30 if two_step else 60)  # the new state's build serves the first step


@pytest.mark.parametrize("second_speed, builds", [(0.12, 1), (0.2, 2)])
def test_two_step_lists_are_rebuilt_when_a_tool_speeds_up(second_speed, builds):
    """A tool more than a quarter faster than at the build outruns its part of the skins: the second
    step of a two-step list builds anew."""
    geometry, _ = cup_geometry(inner=0.02, wall=0.003, depth=0.02)
    solver = solver_with(200, flat_terrain(), tools=[geometry], neighbor_rebuild="adaptive", neighbor_steps=2)
    solver.set_state(gas(200, solver.config.radius, np.random.default_rng(3)))
    for speed in (0.1, second_speed):
        p = np.array([0.5, -0.1, 0.3])
        solver.step(DT, [(p, np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, speed, 0.0]), np.zeros(3), p)])
    assert solver.neighbor_builds == builds
    solver.set_tools([geometry])  # a new tool: the lists' skins knew the old one's reach
    solver.step(DT, [(p, np.array([0.0, 0.0, 0.0, 1.0]), np.array([0.0, second_speed, 0.0]), np.zeros(3), p)])
    assert solver.neighbor_builds == builds + 1


def test_unlisted_contacts_are_detected():
    """The check above can fail: skins far too thin for the motion leave contacts unlisted."""
    unlisted, _ = gas_swept_by_a_cup(0.25, steps=20, adaptive_skin_floor=0.0, adaptive_speed_factor=0.3)
    assert unlisted.sum() > 100


def test_bad_material_is_rejected():
    solver = solver_with(10)
    with pytest.raises(ValueError, match="density"):
        solver.set_material(-1.0, 0.9, 0.1)
    with pytest.raises(ValueError, match="friction"):
        solver.set_material(1500.0, float("nan"), 0.1)
    with pytest.raises(ValueError, match="positions"):
        solver.set_state(np.zeros((5, 3)))
    with pytest.raises(ValueError, match="tool pose"):
        solver.step(DT, [(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3))])  # no COM
    with pytest.raises(ValueError, match="one tool pose"):
        solver.step(DT, [])


def _quat_mul(a, b):
    """Hamilton product of xyzw quaternions (float64, for the check below)."""
    (ax, ay, az, aw), (bx, by, bz, bw) = a, b
    return np.array([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz])


def _rotate(q, v):
    u, w = np.asarray(q[:3]), q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def test_tool_moves_on_with_its_velocity_within_a_step():
    """The substeps' tool poses (computed on the device from the pose at the step's start) against
    the exact motion in float64: position p0 + v t, rotation exp(w t) q0, centre of mass carried
    along, and the bounding sphere rotated with the tool; a tool turning 0 rad/s stays put."""
    geometry, _ = cup_geometry()
    substeps = 4
    config = GranularConfig(particles_per_env=10, substeps=substeps)
    solver = GranularSolver(config, 2, [flat_terrain()] * 2)
    solver.set_tools([geometry, geometry])
    rng = np.random.default_rng(12)
    q0 = rng.normal(size=4)
    q0 /= np.linalg.norm(q0)
    poses = [(np.array([0.4, 0.1, 0.2]), q0, np.array([0.3, -0.2, 0.1]), np.array([2.0, -1.0, 3.0]),
              np.array([0.41, 0.12, 0.19])),
             (np.array([0.5, 0.0, 0.1]), np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3), np.zeros(3),
              np.array([0.5, 0.0, 0.1]))]
    solver.step(DT, poses)
    pos, rot, com = solver.tool_pos.numpy(), solver.tool_rot.numpy(), solver.tool_com.numpy()
    for e, (p0, q, v, w, c0) in enumerate(poses):
        for sub in range(substeps):
            t = DT * (sub + 1) / substeps
            angle = np.linalg.norm(w) * t
            turn = np.array([0.0, 0.0, 0.0, 1.0]) if angle == 0 else \
                np.concatenate([np.sin(angle / 2) * w / np.linalg.norm(w), [np.cos(angle / 2)]])
            k = e * substeps + sub
            np.testing.assert_allclose(pos[k], p0 + v * t, atol=1e-6)
            np.testing.assert_allclose(com[k], c0 + v * t + np.cross(w, c0 - p0) * t, atol=1e-6)
            expected = _quat_mul(turn, q)
            assert min(np.abs(rot[k] - expected).max(), np.abs(rot[k] + expected).max()) < 1e-6
        half = 0.5 * geometry.voxel * (np.array(geometry.values.shape) - 1)
        center = p0 + _rotate(q, geometry.origin + half)
        np.testing.assert_allclose(solver.tool_sphere.numpy()[e], [*center, np.linalg.norm(half)], atol=1e-6)
