"""Granular regolith: position-based dynamics of equal spheres in NVIDIA Warp, many environments at once.

Method (Macklin et al. 2014, "Unified Particle Physics for Real-Time Applications", granular
section; substepping after Macklin et al. 2019, "Small Steps in Physics Simulation"):

Each physics step is split into `substeps`. Per substep of length h:
  1. predict:      v += g h;  x_prev = x;  x += v h   (displacement clamped to keep contacts resolvable)
  2. neighbours:   (before a step's substeps, every step or every few) lists of the pairs within
                   the interaction distance plus a skin for the motion until the next build, fixed or
                   per pair (GranularConfig.neighbor_rebuild), from one cell grid over all
                   environments, keyed by environment so that environments never interact although
                   they overlap in space (one launch for all environments)
  3. `iterations` x
       particle-particle contacts, Jacobi: each particle gathers the corrections of all its
         contacts (non-penetration, static/kinetic friction at position level, cohesion), scaled
         by min(relaxation / max(n_i, n_j), 1) with the contact counts n of the previous iteration
         (over-relaxation never pushes a pair past its own full correction). Using
         the same factor for both particles of a pair keeps each pair's correction equal and
         opposite (mass-weighted), so particle-particle contacts conserve momentum exactly.
       particle-shape contacts (terrain heightfield, pedestal box, patch walls, the moving tool
         as a signed distance field), projected per particle. The tool is kinematic during the
         substeps (it moves with the MuJoCo body's velocity); every correction it applies is an
         impulse m dx / h on the particle, and minus that impulse goes to the tool.
  4. velocities:   v = (x - x_prev) / h; a particle slower than `sleep_speed` for `sleep_substeps`
                   substeps in a row that rests on other particles and does not touch the tool is put
                   back where it was (sleeping, Macklin 2014, 4.5), which stops the slow creep of a
                   Jacobi-solved pile; free-flying particles and particles the tool pushes never sleep
  Quiet particles (GranularConfig.skip_quiet, on the CPU): a sleeping particle whose listed
  neighbours all sleep too would only be put back where it was at the substep's end, so each
  substep marks them first and skips their contact pass and shape projections. Their sleeping neighbours still see them
  move within the substep as they would: a quiet particle replays where it stood after each
  iteration of the last substep in which it was solved (its neighbourhood asleep, every substep
  of a sleeping region repeats the one before). Without the replay, sleeping particles at the
  quiet region's edge (held by a still neighbour against the sag of the others) woke, and the
  quiet region shrank from 94% to 50% of a settled pile. The tool is still tested against quiet
  particles; one it touches is solved and wakes. Awake particles never neighbour a quiet one (an
  awake neighbour makes a particle not quiet), so they move as without skipping.

Friction at position level (Macklin 2014, eq. 24): with penetration d and relative tangential
displacement dt over the substep, remove dt entirely if |dt| < mu_s d (static), else remove
min(mu_k d / |dt|, 1) of it (kinetic). Spheres have no rotational state here, so friction also stands
in for rolling resistance; the pile's angle of repose grows with mu (checked in the tests).

Cohesion is dimensionless, a Bond number: a pair whose gap |xi - xj| - 2r lies in (0, cohesion_range)
attracts with a force of cohesion x (one particle's weight), applied at position level as a pull of
cohesion * |g| h^2 per substep (a share at each iteration, never more than the gap), split by inverse
mass. This is a weak, short-range attraction like the van der Waals forces of fine regolith; it
depends on neither the substep length nor the iteration count.

All environments have the same particle count N; particle i belongs to environment i // N. Arrays
are flat (E * N); per-environment parameters (material, gravity, terrain, tool) are indexed by e.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import warp as wp

wp.config.quiet = True
# Nothing here is differentiated: no adjoint kernels (half the compile time of this module). Fast
# math applies to CUDA only (approximate division and square root, denormals flushed): 1.09-1.13x
# faster steps of 16 x 100k particles on an H200; both threads of a pair still compute the same
# values from the same inputs, so pair corrections stay equal and opposite.
wp.set_module_options({"enable_backward": False, "fast_math": True})

FAR = 1.0e3  # SDF value returned outside a tool's grid: no contact


@dataclasses.dataclass(frozen=True)
class GranularConfig:
    particles_per_env: int = 5000
    radius: float = 0.004  # m
    substeps: int = 4  # per physics step
    # Contact iterations per substep. The iterations, more than the substeps, carry a pile's weight to
    # the ground and set how steep it stays: at mu 0.9, 3000-particle piles stand at 23.7 deg with
    # 4 x 4 and 24.0 with 2 x 4, at 18.6-21.7 deg with 2 iterations (CUDA, seeds 0-3,
    # benchmarks/results/solver_settings.json). 2 x 4 runs 1.6x as fast (16 envs x 100k on one H100,
    # 2026-12-22: 1.03x real time, 4 x 4 0.66x; README) and passes all of tests/test_granular.py on
    # CUDA (on the CPU all but the comparison of a resting pile with and without quiet particles
    # skipped, just outside its bounds): the setting of the paper's scale (the default of
    # scripts/train_excavation.py). 4 x 4 stays the default here, the physical validation's.
    iterations: int = 4
    relaxation: float = 1.0  # Jacobi over-relaxation, capped at a pair's full correction; 1 = plain averaging
    kinetic_friction_ratio: float = 0.85  # mu_k = ratio * mu_s
    cohesion_range: float = 0.2  # as a fraction of the radius
    # Sleep below sleep_threshold x |g| h, the speed gravity adds in one substep (0 disables sleeping).
    # Below 1 a particle that gravity alone accelerates never sleeps; resting particles whose contacts
    # the Jacobi solve leaves slightly unresolved (jitter of order |g| h) do.
    sleep_threshold: float = 0.4
    # Substeps in a row a particle must be that slow before it sleeps: a slide that starts slowly
    # gains less than the threshold in its first substeps and, put back each time, would never start
    # (at 3 substeps x 2 iterations a particle on a 25 deg incline with mu 0.3 did; 1 = at once).
    # And a particle put to sleep before its contacts have settled passes on, at every substep, the
    # unsettled corrections of the substep it froze in: what lies below feels that instead of its
    # weight. A held scoop of 400 particles (cohesion 0 to 0.4) felt 0.944-1.067 x its contents'
    # weight after 4 slow substeps, 0.974-1.009 x after 16 (0.2 x |g| h and 8: 0.983-1.003, but a
    # settled pile's dig 16% slower on the CPU, against 2% for 16).
    sleep_substeps: int = 16
    max_speed: float = 4.0  # m/s, and never more than 0.9 r per substep
    shape_restitution: float = 0.0  # position-based contacts: perfectly inelastic
    # Cells per axis of each environment's (periodic) cell grid; 0: 128 on CUDA, 64 on CPU, halved
    # while all environments' cells would exceed 2^25 (_CellGrid.MAX_CELLS: 128 up to 16
    # environments, 64 up to 128). A period shorter than the pile is wide aliases cells far apart
    # into one query: more candidates, the same lists (the distance test drops them). Every build clears
    # the ends of all cells, 4 bytes each: more than the kernels of a few thousand particles on a CPU
    # at 128 (64 there: 1.10-1.15x faster steps at 3k-20k particles, the same trajectory: a cell
    # shared by distant points only adds candidates that the distance test drops).
    hash_grid_dim: int = 0
    # Cell width over the lists' base radius: with 1 a query visits 27 cells holding about 6 times
    # the candidates its sphere does; smaller cells visit more cells for fewer candidates.
    grid_cell_ratio: float = 1.0
    # Shock propagation (1/m): in the particle-particle solve the lower particle of a pair counts as
    # exp(shock_propagation * dz) times heavier, so stacks stop compressing like a soft fluid under
    # Jacobi iterations. It breaks the transmission of weight through stacks (a scoop would feel only
    # its bottom layer), so it is off (0) for simulation and used only to form piles (pile.py);
    # with 0, pair corrections are exactly equal and opposite.
    shock_propagation: float = 0.0
    # Neighbour (Verlet) lists. A pair is listed when its distance is below the interaction distance
    # (contact plus cohesion range) plus a skin for the motion until the next build.
    # - "always": a fixed skin of neighbor_margin * radius, lists rebuilt every physics step.
    # - "adaptive": rebuilt every neighbor_steps physics steps (more often while a tool moves fast
    #   or speeds up: GranularSolver._build_span), and each pair gets the skin its own motion over
    #   them needs (T = those steps x dt):
    #   adaptive_skin_floor * radius plus adaptive_speed_factor x T x (the speed at which it closes,
    #   the radial part of its relative velocity, plus the surface speed of a tool near either
    #   particle; the factor allows for contacts changing velocities within the step; the floor,
    #   for resting particles that a push sets moving). Resting particles, most of a pile, list
    #   little more than their touching neighbours (10 a particle in a settled pile against 16 with
    #   a fixed skin of one radius), while fast pairs get wider skins than a fixed one gives them.
    #   The particle moving fastest (by own plus tool speed) finds each pair in its cell grid query;
    #   where the slower one's narrower query cannot see it, it enters the pair into the slower one's
    #   list too, so every list stays symmetric. The host decides which steps build from the
    #   cadence and the tool speeds it sends, reading nothing back (one captured CUDA graph for
    #   each kind of step).
    # - "auto": "adaptive" on CUDA; on the CPU the fixed skin, rebuilt only once some particle may
    #   move more than half the skin since the last build by the end of the coming step (its
    #   displacement so far plus the fastest particle's speed, doubled, times dt: no pair can then
    #   close the skin unseen unless a contact more than doubles a particle's speed within one step).
    #   That test reads two numbers back per step, which a CUDA graph cannot; a pile at rest skips
    #   most builds with it on the CPU.
    neighbor_margin: float = 1.0
    adaptive_skin_floor: float = 0.25
    adaptive_speed_factor: float = 1.5
    neighbor_steps: int = 1  # adaptive lists: physics steps per build
    max_neighbors: int = 48  # per particle and build; more are dropped and counted (lost_neighbors)
    neighbor_rebuild: str = "auto"  # "auto" | "always" | "adaptive"
    # Keep the particles stored in cell order: every list build permutes what each particle carries
    # (position, velocity, inverse mass, contact count, sleep counter) into the order of the cell
    # grid it just sorted, so the threads of a warp handle neighbouring particles and their gathers
    # of neighbours' data hit the same cache lines. Indices seen from the host (positions(),
    # set_state(), ...) stay those set_state() gave: particle_id maps storage slots back to them.
    # 16 envs x 100k on an H200: device steps 3-6% faster (piles spawn in lattice order, which
    # already gave most of the locality); on a 2-core CPU, 20k particles: the same within noise.
    spatial_sort: bool = True
    # Adaptive lists: a resting particle keeps its list at a build instead of querying the cell grid
    # again (asleep, away from the tool, within keep_drift * radius of where its list was built);
    # the particles that do query enter themselves into a kept list that lacks them. A settled pile
    # is asleep but where a tool digs, so most of a build's queries go. Storage is then sorted only
    # at every sort_every-th build (a sort renumbers the particles and every list is built anew);
    # between sorts the particles that move (a few near the tool) drift out of cell order.
    keep_resting_lists: bool = True
    keep_drift: float = 0.02
    sort_every: int = 8
    # Skip quiet particles (asleep, and so is every listed neighbour) in each substep's contact
    # pass and shape projections (see the module's docstring): 94% of a settled 20k pile after
    # 0.2 s at rest (CPU), as many asleep as without skipping (98%), positions within 1e-5 m.
    # Once a tool has woken a pile, fewer are quiet: 11% of that pile after a plate pushed 20 cm
    # through it (as many awake as without skipping). None: on the CPU (a settled pile's dig 2.0-2.4x
    # as fast), off on CUDA, where skipping made every scene measured slower, 16 x 100k at 4 x 4 on
    # one H200 (benchmarks/bench_granular.py): the plate's dig by 6%, the collapse by 2-3%, even the
    # pile at rest with 56% quiet by 4-5%. A warp of 32 threads saves only where all are quiet, and
    # marking them costs a pass over the lists each substep.
    skip_quiet: bool | None = None
    cuda_graph: bool = True  # capture each physics step in a CUDA graph on CUDA devices


# --------------------------------------------------------------------------------------- kernels
@wp.kernel
def _predict(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3),
             dx: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float), gravity: wp.array(dtype=wp.vec3),
             n_per_env: int, h: float, max_disp: float):
    i = wp.tid()
    x_prev[i] = x[i]
    dx[i] = wp.vec3()
    if inv_mass[i] == 0.0:
        return
    vi = v[i] + gravity[i // n_per_env] * h
    disp = vi * h
    n = wp.length(disp)
    if n > max_disp:
        disp = disp * (max_disp / n)
        vi = disp / h
    v[i] = vi
    x[i] = x[i] + disp


@wp.func
def _friction_correction(rel: wp.vec3, normal: wp.vec3, penetration: float, mu_s: float, mu_k: float):
    tangential = rel - normal * wp.dot(rel, normal)
    t_len = wp.length(tangential)
    if t_len <= 0.0:
        return wp.vec3()
    if t_len < mu_s * penetration:
        return -tangential
    return -tangential * wp.min(mu_k * penetration / t_len, 1.0)


@wp.kernel
def _approach_speeds(x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), n_per_env: int,
                     tool_active: wp.array(dtype=wp.int32), tool_sphere: wp.array(dtype=wp.vec4),
                     tool_speed: wp.array(dtype=float), near_tool: float, base: float, speed_dt: float,
                     tool_part: wp.array(dtype=float), approach: wp.array(dtype=float),
                     query_radius: wp.array(dtype=float), keep_allowed: int,
                     slow_substeps: wp.array(dtype=wp.int32), sleep_substeps: int,
                     x_listed: wp.array(dtype=wp.vec3), keep_drift: float, neighbors: wp.array(dtype=wp.int32),
                     neighbor_count: wp.array(dtype=wp.int32), extra_count: wp.array(dtype=wp.int32),
                     max_neighbors: int, extra_slots: int, keep: wp.array(dtype=wp.int32)):
    """Adaptive lists: how fast particle i may close on others this step (its speed, plus the tool's
    surface speed if it is within near_tool of the tool's bounding sphere), and the radius its hash
    grid query needs to find every pair whose partner is no faster by that measure.

    With keep_allowed, a resting particle keeps its list instead of querying (keep[i] = 1; see
    GranularConfig.keep_resting_lists): asleep (so v = 0), away from the tool, within keep_drift of
    where its list was built, its list and extra slots fitting its own slots; the extra slots that
    partners filled are merged into its own part, which the build then leaves alone."""
    i = wp.tid()
    e = i // n_per_env
    t = float(0.0)
    if tool_active[e] != 0:
        sphere = tool_sphere[e]
        reach = sphere[3] + near_tool + speed_dt * tool_speed[e]
        if wp.length(x[i] - wp.vec3(sphere[0], sphere[1], sphere[2])) < reach:
            t = tool_speed[e]
    a = wp.length(v[i]) + t
    tool_part[i] = t
    approach[i] = a
    query_radius[i] = base + 2.0 * speed_dt * a
    keep[i] = 0
    if keep_allowed == 0 or slow_substeps[i] < sleep_substeps or t != 0.0:
        return
    if wp.length_sq(x[i] - x_listed[i]) > keep_drift * keep_drift:
        return
    own = neighbor_count[i]
    extra = extra_count[i]
    if extra > extra_slots or own + extra > max_neighbors:  # overflowed, or no room to merge: query
        return
    n = neighbor_count.shape[0]
    for k in range(extra):
        neighbors[(own + k) * n + i] = neighbors[(max_neighbors + k) * n + i]
    neighbor_count[i] = own + extra
    keep[i] = 1


@wp.kernel
def _tool_substep_poses(state: wp.array(dtype=float), bounds: wp.array(dtype=wp.vec4), dt: float, substeps: int,
                        tool_pos: wp.array(dtype=wp.vec3), tool_rot: wp.array(dtype=wp.quat),
                        tool_com: wp.array(dtype=wp.vec3), tool_lin_vel: wp.array(dtype=wp.vec3),
                        tool_ang_vel: wp.array(dtype=wp.vec3), tool_sphere: wp.array(dtype=wp.vec4)):
    """The tools' poses at the end of each substep, from their state at the step's start (state: per
    environment position, xyzw quaternion, linear and angular velocity, centre of mass, 16 floats)
    moving on with that velocity; and per environment its velocities and its bounding sphere in the
    world (bounds: the sphere in the tool frame). Thread e * substeps + sub."""
    k = wp.tid()
    e = k // substeps
    sub = k - e * substeps
    b = e * 16
    p0 = wp.vec3(state[b], state[b + 1], state[b + 2])
    q0 = wp.quat(state[b + 3], state[b + 4], state[b + 5], state[b + 6])
    v = wp.vec3(state[b + 7], state[b + 8], state[b + 9])
    w = wp.vec3(state[b + 10], state[b + 11], state[b + 12])
    c0 = wp.vec3(state[b + 13], state[b + 14], state[b + 15])
    t = dt * float(sub + 1) / float(substeps)
    r = w * t
    angle = wp.length(r)
    turn = wp.quat_identity()
    if angle > 1.0e-6:
        turn = wp.quat_from_axis_angle(r / angle, angle)
    else:  # first order (and exact to float32 rounding) near zero angle
        turn = wp.normalize(wp.quat(0.5 * r[0], 0.5 * r[1], 0.5 * r[2], 1.0))
    tool_pos[k] = p0 + v * t
    tool_com[k] = c0 + v * t + wp.cross(w, c0 - p0) * t
    tool_rot[k] = turn * q0
    if sub == 0:
        tool_lin_vel[e] = v
        tool_ang_vel[e] = w
        sphere = bounds[e]
        center = p0 + wp.quat_rotate(q0, wp.vec3(sphere[0], sphere[1], sphere[2]))
        tool_sphere[e] = wp.vec4(center[0], center[1], center[2], sphere[3])


# Cell grid: the particles sorted by (environment, cell), with their positions in that order. Cells
# are cubes of a given width on a periodic lattice of dim^3 cells per environment; cell_start/end
# delimit each cell's run of the sorted order. Environments never share a cell, so a query needs no
# group filter (Warp's grouped hash grid binary-searches each of the 27 cells it visits), and a
# candidate's position is read from the sorted copy (a cell's particles lie side by side) before
# its index is.
@wp.func
def _cell_coord(value: float, inv_width: float):
    return int(wp.floor(wp.clamp(value * inv_width, -1.0e9, 1.0e9)))  # clamped: no overflow


@wp.func
def _cell_index(env: int, cx: int, cy: int, cz: int, dim: int):
    x = cx % dim
    y = cy % dim
    z = cz % dim
    if x < 0:
        x += dim
    if y < 0:
        y += dim
    if z < 0:
        z += dim
    return ((env * dim + z) * dim + y) * dim + x


@wp.kernel
def _cell_keys(x: wp.array(dtype=wp.vec3), n_per_env: int, inv_width: float, dim: int,
               keys: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32)):
    i = wp.tid()
    p = x[i]
    keys[i] = _cell_index(i // n_per_env, _cell_coord(p[0], inv_width), _cell_coord(p[1], inv_width),
                          _cell_coord(p[2], inv_width), dim)
    ids[i] = i


@wp.kernel
def _cell_ranges(keys: wp.array(dtype=wp.int32), ids: wp.array(dtype=wp.int32), x: wp.array(dtype=wp.vec3),
                 count: int, cell_start: wp.array(dtype=wp.int32), cell_end: wp.array(dtype=wp.int32),
                 sorted_x: wp.array(dtype=wp.vec3)):
    """After the sort: the first and one-past-last sorted index of each occupied cell (cell_end was
    zeroed, so an empty cell's range is empty whatever its stale start), and the sorted positions."""
    k = wp.tid()
    key = keys[k]
    if k == 0:
        cell_start[key] = k
    elif keys[k - 1] != key:
        cell_start[key] = k
    if k == count - 1:
        cell_end[key] = k + 1
    elif keys[k + 1] != key:
        cell_end[key] = k + 1
    sorted_x[k] = x[ids[k]]


@wp.kernel
def _build_neighbors(sorted_ids: wp.array(dtype=wp.int32), sorted_x: wp.array(dtype=wp.vec3),
                     cell_start: wp.array(dtype=wp.int32), cell_end: wp.array(dtype=wp.int32), dim: int,
                     inv_width: float, n_per_env: int,
                     x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), base: float, speed_dt: float,
                     tool_part: wp.array(dtype=float), approach: wp.array(dtype=float),
                     query_radius: wp.array(dtype=float), max_neighbors: int, extra_slots: int,
                     neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
                     extra_count: wp.array(dtype=wp.int32), lost: wp.array(dtype=wp.int32),
                     keep: wp.array(dtype=wp.int32), x_listed: wp.array(dtype=wp.vec3)):
    """Neighbour lists, once per build (Small Steps: detect once, solve every substep).

    Fixed skin (speed_dt == 0): pairs closer than base. Adaptive: pairs closer than
    base + speed_dt * (closing speed + tool parts), found by the faster particle's query (query_radius);
    where the slower one's query misses the pair, the faster one writes itself into the slower one's
    extra slots. Both threads of a pair evaluate the same expressions on the same stored values, so
    they agree on every decision. Slot k of particle i is neighbors[k * n + i]: the threads of a
    warp, consecutive particles, read one slot as one coalesced transaction; extra slot k is slot
    max_neighbors + k. Threads run in cell order (thread t: the t-th particle of the sorted order),
    so neighbouring threads read the same cells. A list holds its pairs in the order of the cells
    (z, y, x) and, within a cell, of the particles' indices.

    A particle that keeps its list (keep, from _approach_speeds) runs no query. Its pairs with
    particles that query are found by them, since it is the slower of each (approach 0); where its
    kept list lacks such a partner, the partner enters itself into its extra slots."""
    tid = wp.tid()
    i = sorted_ids[tid]
    if keep[i] != 0:
        return
    n = neighbor_count.shape[0]
    env = i // n_per_env
    xi = x[i]
    adaptive = speed_dt > 0.0
    qi = base
    # i's values, read once: the loop writes arrays that the compiler cannot tell apart from these,
    # so it would read them again for every pair
    vi = wp.vec3()
    tool_i = float(0.0)
    approach_i = float(0.0)
    if adaptive:
        qi = query_radius[i]
        vi = v[i]
        tool_i = tool_part[i]
        approach_i = approach[i]
    qi2 = qi * qi
    count = int(0)
    x_listed[i] = xi
    x0 = _cell_coord(xi[0] - qi, inv_width)
    y0 = _cell_coord(xi[1] - qi, inv_width)
    z0 = _cell_coord(xi[2] - qi, inv_width)
    # at most one period per axis: a wrapped range would visit a cell twice
    x1 = wp.min(_cell_coord(xi[0] + qi, inv_width), x0 + dim - 1)
    y1 = wp.min(_cell_coord(xi[1] + qi, inv_width), y0 + dim - 1)
    z1 = wp.min(_cell_coord(xi[2] + qi, inv_width), z0 + dim - 1)
    for cz in range(z0, z1 + 1):
        for cy in range(y0, y1 + 1):
            for cx in range(x0, x1 + 1):
                cell = _cell_index(env, cx, cy, cz, dim)
                for s in range(cell_start[cell], cell_end[cell]):
                    xj = sorted_x[s]
                    d2 = wp.length_sq(xi - xj)
                    if d2 >= qi2:
                        continue
                    j = sorted_ids[s]
                    if j == i:
                        continue
                    if adaptive:
                        # how fast the pair closes: moving apart or side by side it does not (a
                        # distance shrinks at most by its radial component of the relative velocity,
                        # for constant velocities)
                        rel = vi - v[j]
                        closing = wp.length(rel)
                        if d2 > 1.0e-18:
                            closing = wp.max(-wp.dot(rel, xi - xj) / wp.sqrt(d2), 0.0)
                        limit = base + speed_dt * (closing + (tool_i + tool_part[j]))
                        if d2 >= limit * limit:
                            continue
                        enter = int(0)  # i enters the pair into j's list
                        if keep[j] != 0:
                            # j's kept list is read-only during the build (its extra slots were
                            # merged into it): i is listed already or enters it
                            enter = int(1)
                            for k in range(neighbor_count[j]):
                                if neighbors[k * n + j] == i:
                                    enter = 0
                        elif approach[j] < approach_i:
                            qj = query_radius[j]
                            if d2 >= qj * qj:  # j's own query cannot see i
                                enter = int(1)
                        if enter != 0:
                            k = wp.atomic_add(extra_count, j, 1)
                            if k < extra_slots:
                                neighbors[(max_neighbors + k) * n + j] = i
                            else:
                                wp.atomic_add(lost, 0, 1)
                    if count < max_neighbors:
                        neighbors[count * n + i] = j
                        count += 1
                    else:
                        wp.atomic_add(lost, 0, 1)
    neighbor_count[i] = count


@wp.kernel
def _gather_particles(order: wp.array(dtype=wp.int32), x: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                      inv_mass: wp.array(dtype=float), counts: wp.array(dtype=wp.int32),
                      slow_substeps: wp.array(dtype=wp.int32), particle_id: wp.array(dtype=wp.int32),
                      path: wp.array(dtype=wp.vec3), x_out: wp.array(dtype=wp.vec3), v_out: wp.array(dtype=wp.vec3),
                      inv_mass_out: wp.array(dtype=float), counts_out: wp.array(dtype=wp.int32),
                      slow_out: wp.array(dtype=wp.int32), id_out: wp.array(dtype=wp.int32),
                      path_out: wp.array(dtype=wp.vec3), iterations: int):
    """Spatial sort: slot t receives the particle at slot order[t] (the cell grid's sorted order),
    with everything it carries from step to step; order[t] becomes t, since the grid now describes
    the sorted storage (each thread reads and writes only its own entry)."""
    t = wp.tid()
    s = order[t]
    x_out[t] = x[s]
    v_out[t] = v[s]
    inv_mass_out[t] = inv_mass[s]
    counts_out[t] = counts[s]
    slow_out[t] = slow_substeps[s]
    id_out[t] = particle_id[s]
    n = x.shape[0]
    for k in range(iterations):
        path_out[k * n + t] = path[k * n + s]
    order[t] = t


@wp.kernel
def _sort_extra_slots(neighbors: wp.array(dtype=wp.int32), extra_count: wp.array(dtype=wp.int32),
                      max_neighbors: int, extra_slots: int):
    """Extra slots fill in the order of atomic increments, which varies between runs on a GPU: sorted
    (insertion sort; most particles have none), the lists, and so the sums over them, are the same
    for the same state on every run."""
    i = wp.tid()
    n = extra_count.shape[0]
    m = wp.min(extra_count[i], extra_slots)
    for a in range(1, m):
        value = neighbors[(max_neighbors + a) * n + i]
        b = a - 1
        while b >= 0 and neighbors[(max_neighbors + b) * n + i] > value:
            neighbors[(max_neighbors + b + 1) * n + i] = neighbors[(max_neighbors + b) * n + i]
            b -= 1
        neighbors[(max_neighbors + b + 1) * n + i] = value


@wp.func
def _list_slot(k: int, own: int, max_neighbors: int):
    """Slot of a particle's k-th listed neighbour: its own query's first, then the extra slots
    (after max_neighbors) that faster partners entered."""
    if k < own:
        return k
    return max_neighbors + k - own


@wp.kernel
def _unlisted_contacts(sorted_ids: wp.array(dtype=wp.int32), sorted_x: wp.array(dtype=wp.vec3),
                       cell_start: wp.array(dtype=wp.int32), cell_end: wp.array(dtype=wp.int32), dim: int,
                       inv_width: float, n_per_env: int, x: wp.array(dtype=wp.vec3), interaction_dist: float,
                       neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
                       extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
                       result: wp.array(dtype=wp.int32)):
    """Pairs (i < j) within the interaction distance now that i's current list does not hold: contacts
    the solver cannot see until the next build (a diagnostic; the lists' skins should make it 0). The
    grid holds the current positions in cells of the interaction distance: 27 cells cover a query."""
    i = wp.tid()
    n = neighbor_count.shape[0]
    env = i // n_per_env
    xi = x[i]
    own = neighbor_count[i]
    listed = own + wp.min(extra_count[i], extra_slots)
    c = wp.vec3i(_cell_coord(xi[0], inv_width), _cell_coord(xi[1], inv_width), _cell_coord(xi[2], inv_width))
    for cz in range(c[2] - 1, c[2] + 2):
        for cy in range(c[1] - 1, c[1] + 2):
            for cx in range(c[0] - 1, c[0] + 2):
                cell = _cell_index(env, cx, cy, cz, dim)
                for s in range(cell_start[cell], cell_end[cell]):
                    j = sorted_ids[s]
                    if j <= i or wp.length(xi - sorted_x[s]) >= interaction_dist:
                        continue
                    found = int(0)
                    for k in range(listed):
                        slot = _list_slot(k, own, max_neighbors)
                        if neighbors[slot * n + i] == j:
                            found = 1
                    if found == 0:
                        wp.atomic_add(result, 0, 1)


@wp.kernel
def _mark_fast(v: wp.array(dtype=wp.vec3), particle_id: wp.array(dtype=wp.int32), envs: wp.array(dtype=wp.int32),
               n_per_env: int, speed2: float, marked: wp.array(dtype=wp.int32), counts: wp.array(dtype=wp.int32)):
    """For the k-th listed environment: counts[2k] its particles faster than sqrt(speed2) now,
    counts[2k + 1] those among them marked for the first time. Marks are by particle index, so they
    follow particles through storage sorts."""
    k, t = wp.tid()
    s = envs[k] * n_per_env + t
    vs = v[s]
    if wp.dot(vs, vs) > speed2:
        wp.atomic_add(counts, 2 * k, 1)
        p = particle_id[s]
        if marked[p] == 0:
            marked[p] = 1
            wp.atomic_add(counts, 2 * k + 1, 1)


@wp.kernel
def _max_displacement(x: wp.array(dtype=wp.vec3), x_listed: wp.array(dtype=wp.vec3),
                      v: wp.array(dtype=wp.vec3), result: wp.array(dtype=float)):
    i = wp.tid()
    wp.atomic_max(result, 0, wp.length(x[i] - x_listed[i]))
    wp.atomic_max(result, 1, wp.length(v[i]))


@wp.kernel
def _mark_quiet(neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
                extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
                slow_substeps: wp.array(dtype=wp.int32), sleep_substeps: int, quiet: wp.array(dtype=wp.int32)):
    """quiet[i] = 1 where particle i sleeps and so does every particle in its list (at a substep's
    start, before anything moves)."""
    i = wp.tid()
    quiet[i] = 0
    if slow_substeps[i] < sleep_substeps:
        return
    n = neighbor_count.shape[0]
    own = neighbor_count[i]
    for k in range(own + wp.min(extra_count[i], extra_slots)):
        if slow_substeps[neighbors[_list_slot(k, own, max_neighbors) * n + i]] < sleep_substeps:
            return
    quiet[i] = 1


@wp.kernel
def _particle_contacts(neighbors: wp.array(dtype=wp.int32), neighbor_count: wp.array(dtype=wp.int32),
                       extra_count: wp.array(dtype=wp.int32), max_neighbors: int, extra_slots: int,
                       x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3),
                       inv_mass: wp.array(dtype=float), counts_prev: wp.array(dtype=wp.int32),
                       friction: wp.array(dtype=float), cohesion: wp.array(dtype=float),
                       gravity: wp.array(dtype=wp.vec3), h2_per_iteration: float, n_per_env: int,
                       radius: float, cohesion_gap: float, kinetic_ratio: float, relaxation: float,
                       shock: float, quiet: wp.array(dtype=wp.int32), delta: wp.array(dtype=wp.vec3),
                       counts: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if quiet[i] != 0:  # no correction; its count stands for the averaging of its neighbours
        delta[i] = wp.vec3()
        counts[i] = counts_prev[i]
        return
    n = neighbor_count.shape[0]
    e = i // n_per_env
    xi = x[i]
    wi = inv_mass[i]
    ci = counts_prev[i]
    mu_s = friction[e]
    mu_k = kinetic_ratio * mu_s
    # the pull of cohesion x weight over a substep, spread over its iterations: applied in full at
    # each one, a lone pair's pull grew with the iteration count (4 x 4 pulled 4 x the Bond number)
    cohesion_pull = cohesion[e] * wp.length(gravity[e]) * h2_per_iteration
    dxi = xi - x_prev[i]
    contact_dist = 2.0 * radius
    reach = contact_dist + cohesion_gap
    correction = wp.vec3()
    n_contacts = int(0)
    own = neighbor_count[i]
    # Few instructions per neighbour: neither memory nor latency bounds this pass
    # (benchmarks/bench_contact_kernel.py); the squared-distance reach test, one reciprocal and one
    # division made whole steps 2% faster on an H200. Both threads of a pair compute the same values
    # (d2, dist, wi + wj) and exactly opposite normals, so pair corrections stay equal and opposite.
    for k in range(own + wp.min(extra_count[i], extra_slots)):
        j = neighbors[_list_slot(k, own, max_neighbors) * n + i]
        xj = x[j]
        d = xi - xj
        d2 = wp.dot(d, d)
        if d2 >= reach * reach or d2 < 1.0e-18:
            continue  # most listed neighbours: decided before reading anything else of j, and no root
        wj = inv_mass[j]
        if wi + wj == 0.0:
            continue
        inv_dist = 1.0 / wp.sqrt(d2)
        dist = d2 * inv_dist
        normal = d * inv_dist
        # i's share of the pair's correction by inverse mass; with shock propagation the lower
        # particle counts as heavier by exp(shock * height difference) (Macklin et al. 2014, 5.4)
        share = wi / (wi + wj)
        if shock != 0.0 and wi > 0.0:  # exp(0) = 1: skip the exponential where it is off (simulation)
            share = 1.0 / (1.0 + wj / wi * wp.exp(wp.clamp(shock * (xj[2] - xi[2]), -30.0, 30.0)))
        # never more than the pair's full correction: a lone contact is solved exactly
        weight = wp.min(relaxation / float(wp.max(wp.max(ci, counts_prev[j]), 1)), 1.0) * share
        if dist < contact_dist:
            n_contacts += 1
            penetration = contact_dist - dist
            # non-penetration plus friction on the relative tangential displacement of this substep
            rel = dxi - (xj - x_prev[j])
            corr = normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
            correction += corr * weight
        elif cohesion_pull > 0.0:
            correction -= normal * (wp.min(cohesion_pull, dist - contact_dist) * weight)
    delta[i] = correction
    counts[i] = n_contacts


@wp.func
def _old_penetration(penetration: float, normal: wp.vec3, rel: wp.vec3):
    """How much of a shape contact's penetration already existed at the substep's start (the
    particle's motion relative to the surface, rel, accounts for the rest). Resolving that part must
    not turn into velocity, or overlaps (from SDF interpolation at creases, or spawning) would eject
    particles: it is applied to x_prev as well (Macklin et al. 2014, 4.4, pre-stabilization)."""
    return wp.clamp(penetration + wp.dot(normal, rel), 0.0, penetration)


@wp.func
def _sample_sdf(values: wp.array(dtype=float), base: int, nx: int, ny: int, nz: int, origin: wp.vec3,
                voxel: float, p: wp.vec3):
    """Trilinear signed distance and its gradient at p (grid frame); FAR outside the grid."""
    u = (p - origin) / voxel
    if u[0] < 0.0 or u[1] < 0.0 or u[2] < 0.0:
        return wp.vec4(0.0, 0.0, 0.0, FAR)
    if u[0] > float(nx - 1) or u[1] > float(ny - 1) or u[2] > float(nz - 1):
        return wp.vec4(0.0, 0.0, 0.0, FAR)
    i0 = wp.min(int(wp.floor(u[0])), nx - 2)
    j0 = wp.min(int(wp.floor(u[1])), ny - 2)
    k0 = wp.min(int(wp.floor(u[2])), nz - 2)
    fx = u[0] - float(i0)
    fy = u[1] - float(j0)
    fz = u[2] - float(k0)
    sx = ny * nz
    sy = nz
    b = base + i0 * sx + j0 * sy + k0
    c000 = values[b]
    c001 = values[b + 1]
    c010 = values[b + sy]
    c011 = values[b + sy + 1]
    c100 = values[b + sx]
    c101 = values[b + sx + 1]
    c110 = values[b + sx + sy]
    c111 = values[b + sx + sy + 1]
    c00 = c000 + (c001 - c000) * fz
    c01 = c010 + (c011 - c010) * fz
    c10 = c100 + (c101 - c100) * fz
    c11 = c110 + (c111 - c110) * fz
    c0 = c00 + (c01 - c00) * fy
    c1 = c10 + (c11 - c10) * fy
    d = c0 + (c1 - c0) * fx
    gx = c1 - c0
    gy = (c01 - c00) * (1.0 - fx) + (c11 - c10) * fx
    gz = ((c001 - c000) * (1.0 - fy) + (c011 - c010) * fy) * (1.0 - fx) \
        + ((c101 - c100) * (1.0 - fy) + (c111 - c110) * fy) * fx
    return wp.vec4(gx / voxel, gy / voxel, gz / voxel, d)


@wp.func
def _terrain_height(heights: wp.array(dtype=float), base: int, nx: int, ny: int, origin: wp.vec2,
                    cell: float, x: float, y: float):
    """Bilinear height and slope (dh/dx, dh/dy) of a heightfield; clamped at the patch border."""
    u = wp.clamp((x - origin[0]) / cell, 0.0, float(nx - 1))
    w = wp.clamp((y - origin[1]) / cell, 0.0, float(ny - 1))
    i0 = wp.min(int(wp.floor(u)), nx - 2)
    j0 = wp.min(int(wp.floor(w)), ny - 2)
    fx = u - float(i0)
    fy = w - float(j0)
    b = base + j0 * nx + i0
    h00 = heights[b]
    h10 = heights[b + 1]
    h01 = heights[b + nx]
    h11 = heights[b + nx + 1]
    h0 = h00 + (h10 - h00) * fx
    h1 = h01 + (h11 - h01) * fx
    height = h0 + (h1 - h0) * fy
    dhdx = ((h10 - h00) * (1.0 - fy) + (h11 - h01) * fy) / cell
    dhdy = (h1 - h0) / cell
    return wp.vec3(dhdx, dhdy, height)


@wp.kernel
def _shape_contacts(
        x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
        friction: wp.array(dtype=float), n_per_env: int, radius: float, kinetic_ratio: float, h: float,
        # terrain heightfields, one per environment, common shape
        heights: wp.array(dtype=float), t_nx: int, t_ny: int, t_origin: wp.array(dtype=wp.vec2), t_cell: float,
        # pedestal: an axis-aligned box (the same in every environment)
        ped_center: wp.vec3, ped_half: wp.vec3,
        # the tool, kinematic over the substep: pose at the end of the substep and its velocity
        # (tool_pos, tool_rot, tool_com are (E * substeps): entry e * substeps + sub)
        tool_active: wp.array(dtype=wp.int32), sub: int, substeps: int, tool_pos: wp.array(dtype=wp.vec3),
        tool_rot: wp.array(dtype=wp.quat), tool_lin_vel: wp.array(dtype=wp.vec3),
        tool_ang_vel: wp.array(dtype=wp.vec3), tool_com: wp.array(dtype=wp.vec3),
        sdf: wp.array(dtype=float), s_nx: int, s_ny: int, s_nz: int, s_origin: wp.array(dtype=wp.vec3),
        s_voxel: wp.array(dtype=float),
        # outputs: impulse and angular impulse (about the tool COM) that the particles apply to the tool,
        # and which particles touch it
        tool_impulse: wp.array(dtype=wp.vec3), tool_angular_impulse: wp.array(dtype=wp.vec3),
        touches_tool: wp.array(dtype=wp.int32), dx: wp.array(dtype=wp.vec3), delta: wp.array(dtype=wp.vec3),
        quiet: wp.array(dtype=wp.int32), sleep_path: wp.array(dtype=wp.vec3), iteration: int,
        slow_substeps: wp.array(dtype=wp.int32), record_paths: int, record_from: int):
    """First applies the particle-particle corrections of this iteration (delta), then projects
    each particle out of the shapes (one pass over the particles instead of two), and records where
    it stands (sleep_path). A quiet particle replays its recorded path instead; only the tool is
    tested against it, and one that the tool touches is solved. Paths are recorded only where quiet
    particles are skipped at all (record_paths) and only by a particle that may be quiet in the next
    substep (slow for record_from substeps at this one's start: one more and it sleeps); x_prev is
    written only where a contact moved it (most particles touch no shape). Fewer writes, though on an
    H100 the pass took only 1% less."""
    i = wp.tid()
    touches_tool[i] = 0
    if inv_mass[i] == 0.0:
        return
    e = i // n_per_env
    mu_s = friction[e]
    mu_k = kinetic_ratio * mu_s
    pair_delta = delta[i]
    xi = x[i] + pair_delta
    xp = x_prev[i]
    x_in = xi
    xp_in = xp
    touched = int(0)
    prev_moved = int(0)

    # --- tool (moving): signed distance in the tool frame
    if tool_active[e] != 0:
        k = e * substeps + sub
        q = tool_rot[k]
        p_tool = wp.quat_rotate_inv(q, xi - tool_pos[k])
        s = _sample_sdf(sdf, e * s_nx * s_ny * s_nz, s_nx, s_ny, s_nz, s_origin[e], s_voxel[e], p_tool)
        if s[3] < radius:
            g = wp.vec3(s[0], s[1], s[2])
            g_len = wp.length(g)
            if g_len > 1.0e-6:
                normal = wp.quat_rotate(q, g / g_len)
                penetration = radius - s[3]
                surface_disp = (tool_lin_vel[e] + wp.cross(tool_ang_vel[e], xi - tool_pos[k])) * h
                rel = (xi - xp) - surface_disp
                corr = normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
                old = normal * _old_penetration(penetration, normal, rel)
                xi = xi + corr
                xp = xp + old
                prev_moved = 1
                # the velocity change m (corr - old) / h is the impulse on the particle; the tool gets minus it
                impulse = -(corr - old) / (inv_mass[i] * h)
                contact_point = xi - normal * radius
                touches_tool[i] = 1
                touched = 1
                wp.atomic_add(tool_impulse, e, impulse)
                wp.atomic_add(tool_angular_impulse, e, wp.cross(contact_point - tool_com[k], impulse))
    if quiet[i] != 0 and touched == 0:
        x[i] = xp + sleep_path[iteration * x.shape[0] + i]
        return

    # --- pedestal box
    local = xi - ped_center
    qb = wp.vec3(wp.abs(local[0]), wp.abs(local[1]), wp.abs(local[2])) - ped_half
    outside = wp.vec3(wp.max(qb[0], 0.0), wp.max(qb[1], 0.0), wp.max(qb[2], 0.0))
    box_dist = wp.length(outside) + wp.min(wp.max(qb[0], wp.max(qb[1], qb[2])), 0.0)
    if box_dist < radius:
        if box_dist > 0.0:
            n_local = outside / wp.length(outside)
        else:
            # inside: leave through the nearest face
            n_local = wp.vec3(0.0, 0.0, 1.0)
            if qb[0] >= qb[1] and qb[0] >= qb[2]:
                n_local = wp.vec3(1.0, 0.0, 0.0)
            elif qb[1] >= qb[2]:
                n_local = wp.vec3(0.0, 1.0, 0.0)
        normal = wp.vec3(n_local[0] * wp.sign(local[0]), n_local[1] * wp.sign(local[1]),
                         n_local[2] * wp.sign(local[2]))
        penetration = radius - box_dist
        rel = xi - xp
        xp = xp + normal * _old_penetration(penetration, normal, rel)
        xi = xi + normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
        prev_moved = 1

    # --- terrain heightfield (distance approximated by the vertical gap times the normal's z)
    th = _terrain_height(heights, e * t_nx * t_ny, t_nx, t_ny, t_origin[e], t_cell, xi[0], xi[1])
    normal = wp.normalize(wp.vec3(-th[0], -th[1], 1.0))
    gap = (xi[2] - th[2]) * normal[2]
    if gap < radius:
        penetration = radius - gap
        rel = xi - xp
        xp = xp + normal * _old_penetration(penetration, normal, rel)
        xi = xi + normal * penetration + _friction_correction(rel, normal, penetration, mu_s, mu_k)
        prev_moved = 1

    # --- the patch is walled: keep particles over their terrain
    lo = t_origin[e]
    x_lo = lo[0] + radius
    x_hi = lo[0] + float(t_nx - 1) * t_cell - radius
    y_lo = lo[1] + radius
    y_hi = lo[1] + float(t_ny - 1) * t_cell - radius
    xi = wp.vec3(wp.clamp(xi[0], x_lo, x_hi), wp.clamp(xi[1], y_lo, y_hi), xi[2])
    x[i] = xi
    if prev_moved != 0:
        x_prev[i] = xp
    # iteration-major: one iteration's writes are contiguous across threads (coalesced), where
    # particle-major ones were 12 bytes at a stride of iterations x 12
    if record_paths != 0:
        if slow_substeps[i] >= record_from:
            sleep_path[iteration * x.shape[0] + i] = xi - xp
    # what changes velocity: the pair corrections (added as computed: rounded into positions near
    # 0.5 m they would lose their pairwise balance) plus the shape's change minus its
    # pre-existing-penetration part
    dx[i] = dx[i] + pair_delta + (xi - x_in) - (xp - xp_in)


@wp.kernel
def _update_velocities(x: wp.array(dtype=wp.vec3), x_prev: wp.array(dtype=wp.vec3),
                       v: wp.array(dtype=wp.vec3), dx: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
                       contacts: wp.array(dtype=wp.int32), touches_tool: wp.array(dtype=wp.int32),
                       gravity: wp.array(dtype=wp.vec3), n_per_env: int, h: float, sleep_threshold: float,
                       sleep_substeps: int, slow_substeps: wp.array(dtype=wp.int32), max_speed: float,
                       quiet: wp.array(dtype=wp.int32)):
    i = wp.tid()
    if inv_mass[i] == 0.0:
        v[i] = wp.vec3()
        return
    if quiet[i] != 0 and touches_tool[i] == 0:  # put back, and stays asleep
        x[i] = x_prev[i]
        v[i] = wp.vec3()
        return
    # v = (x - x_prev) / h, but summed from the small corrections instead of subtracting two
    # float32 positions (whose rounding, 6e-8 m at 0.5 m, would be 6e-5 m/s per substep)
    vi = v[i] + dx[i] / h
    speed = wp.length(vi)
    sleep_speed = sleep_threshold * wp.length(gravity[i // n_per_env]) * h
    if speed < sleep_speed and contacts[i] > 0 and touches_tool[i] == 0:
        slow = wp.min(slow_substeps[i] + 1, sleep_substeps)
        slow_substeps[i] = slow
        if slow >= sleep_substeps:
            x[i] = x_prev[i]
            vi = wp.vec3()
    else:
        slow_substeps[i] = 0
        if speed > max_speed:
            vi = vi * (max_speed / speed)
    v[i] = vi


# ---------------------------------------------------------------------------------------- solver
@dataclasses.dataclass
class ToolGeometry:
    """A tool's signed distance grid (tool/flange frame): values (nx, ny, nz), negative inside."""

    origin: np.ndarray  # (3,) m, position of voxel (0, 0, 0)
    voxel: float  # m
    values: np.ndarray  # (nx, ny, nz) float32


@dataclasses.dataclass
class TerrainGrid:
    """A heightfield: heights[j, i] is the surface z at (origin_x + i cell, origin_y + j cell)."""

    origin: np.ndarray  # (2,) m
    cell: float  # m
    heights: np.ndarray  # (ny, nx) float32


@dataclasses.dataclass
class Pedestal:
    center: tuple = (0.0, 0.0, -0.075)
    half_extents: tuple = (0.12, 0.12, 0.075)


class _CellGrid:
    """The particles sorted by (environment, cell) on a periodic lattice of dim^3 cells per
    environment (see _cell_keys); rebuilt for a cell width by build() (capturable)."""

    # All environments' cells together: 2 x 128 MB of ranges at most, so 16 environments get 128^3
    # cells each. With 64 (2^24 cells) the period, 64 cells of 8.8 mm (56 cm), was shorter than a
    # settled 100k pile is wide (0.89 x 0.92 m): cells a period apart aliased, and a query's 27 cells
    # held 77 particles against 39 (benchmarks/bench_granular.py, start_candidates_per_query). With
    # 128: list builds 1.34 -> 1.09 ms, 4 x 4 steps 4.5% faster (16 x 100k, one H100).
    MAX_CELLS = 1 << 25

    def __init__(self, num_envs: int, n_per_env: int, dim: int, device):
        while num_envs * dim ** 3 > self.MAX_CELLS and dim > 8:
            dim //= 2
        self.dim, self.n_per_env, self.device = dim, n_per_env, device
        n = num_envs * n_per_env
        cells = num_envs * dim ** 3
        self.key_bits = max(1, int(cells - 1).bit_length())
        self.keys = wp.zeros(2 * n, dtype=wp.int32, device=device)  # radix sort needs twice the count
        self.sorted_ids = wp.zeros(2 * n, dtype=wp.int32, device=device)
        self.sorted_x = wp.zeros(n, dtype=wp.vec3, device=device)
        self.cell_start = wp.zeros(cells, dtype=wp.int32, device=device)
        self.cell_end = wp.zeros(cells, dtype=wp.int32, device=device)
        self.inv_width = 1.0

    def build(self, x: wp.array, width: float) -> None:
        n = x.shape[0]
        self.inv_width = 1.0 / width
        wp.launch(_cell_keys, n, [x, self.n_per_env, self.inv_width, self.dim, self.keys, self.sorted_ids],
                  device=self.device)
        wp.utils.radix_sort_pairs(self.keys, self.sorted_ids, n, end_bit=self.key_bits)
        self.cell_end.zero_()
        wp.launch(_cell_ranges, n, [self.keys, self.sorted_ids, x, n, self.cell_start, self.cell_end,
                                    self.sorted_x], device=self.device)

    def query_args(self) -> list:
        """What a kernel's traversal needs: sorted ids and positions, cell ranges, dim, 1 / width."""
        return [self.sorted_ids, self.sorted_x, self.cell_start, self.cell_end, self.dim, self.inv_width,
                self.n_per_env]


class GranularSolver:
    """Particles of `num_envs` environments, stepped together; CPU and CUDA with the same code."""

    def __init__(self, config: GranularConfig, num_envs: int, terrains: list[TerrainGrid],
                 pedestal: Pedestal = Pedestal(), device: str | None = None):
        if len(terrains) != num_envs:
            raise ValueError(f"need one terrain per environment ({num_envs}), got {len(terrains)}")
        shapes = {t.heights.shape for t in terrains}
        cells = {float(t.cell) for t in terrains}
        if len(shapes) != 1 or len(cells) != 1:
            raise ValueError("all environments' terrains must share one grid shape and cell size")
        self.config = config
        self.num_envs = num_envs
        self.n_per_env = config.particles_per_env
        self.device = wp.get_device(device)
        self.pedestal = pedestal
        n = num_envs * self.n_per_env
        dev = self.device
        self.x = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.v = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.x_prev = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.delta = wp.zeros(n, dtype=wp.vec3, device=dev)
        self.dx = wp.zeros(n, dtype=wp.vec3, device=dev)  # velocity-changing corrections of the substep
        self.inv_mass = wp.zeros(n, dtype=float, device=dev)
        self.counts = wp.zeros(n, dtype=wp.int32, device=dev)
        self.counts_prev = wp.zeros(n, dtype=wp.int32, device=dev)
        if config.neighbor_rebuild not in ("auto", "always", "adaptive"):
            raise ValueError(f"neighbor_rebuild must be 'auto', 'always' or 'adaptive', got {config.neighbor_rebuild!r}")
        if int(config.neighbor_steps) != config.neighbor_steps or config.neighbor_steps < 1:
            raise ValueError(f"neighbor_steps must be an integer >= 1, got {config.neighbor_steps!r}")
        self.adaptive_lists = config.neighbor_rebuild == "adaptive" or (
            config.neighbor_rebuild == "auto" and self.device.is_cuda)
        # adaptive lists: slots for the pairs that faster partners enter (a few per particle at most)
        self.extra_slots = 16 if self.adaptive_lists else 0
        self.neighbors = wp.zeros(n * (config.max_neighbors + self.extra_slots), dtype=wp.int32, device=dev)
        self.neighbor_count = wp.zeros(n, dtype=wp.int32, device=dev)
        self.extra_count = wp.zeros(n, dtype=wp.int32, device=dev)
        self._lost_neighbors = wp.zeros(1, dtype=wp.int32, device=dev)
        self.tool_part = wp.zeros(n, dtype=float, device=dev)
        self.approach = wp.zeros(n, dtype=float, device=dev)
        self.query_radius = wp.zeros(n, dtype=float, device=dev)
        self.touches_tool = wp.zeros(n, dtype=wp.int32, device=dev)
        self.slow_substeps = wp.zeros(n, dtype=wp.int32, device=dev)   # toward sleep_substeps
        self.quiet = wp.zeros(n, dtype=wp.int32, device=dev)  # skipped this substep (skip_quiet)
        self._fast_marked = wp.zeros(n, dtype=wp.int32, device=dev)  # by particle index (count_fast)
        self._fast_ever = np.zeros(num_envs, dtype=np.int64)
        # where each particle stood after each iteration of the last substep it was solved in,
        # relative to x_prev: a quiet particle's neighbours see it go the same way again (entry
        # iteration * n + i)
        self.sleep_path = wp.zeros(n * config.iterations, dtype=wp.vec3, device=dev)
        self.x_listed = wp.zeros(n, dtype=wp.vec3, device=dev)  # where each list was built
        self.keep = wp.zeros(n, dtype=wp.int32, device=dev)  # kept its list at the last build
        # spatial sort: the particle (index as set_state() gave it) in each storage slot, and the
        # buffers a sort gathers into before copying back (recorded launches and captured graphs
        # hold the arrays they were made with: swapping buffers would break them)
        self.particle_id = wp.array(np.arange(n, dtype=np.int32), dtype=wp.int32, device=dev)
        self._stored_in_order = True  # particle_id is the identity (no sort since set_state())
        self._gathered = (wp.zeros(n, dtype=wp.vec3, device=dev), wp.zeros(n, dtype=wp.vec3, device=dev),
                          wp.zeros(n, dtype=float, device=dev), wp.zeros(n, dtype=wp.int32, device=dev),
                          wp.zeros(n, dtype=wp.int32, device=dev), wp.zeros(n, dtype=wp.int32, device=dev),
                          wp.zeros(n * config.iterations, dtype=wp.vec3, device=dev))
        self._counts_valid = False  # contact counts of the previous iteration (Jacobi averaging)
        # the captured physics steps (CUDA), by (dt, its list build's plan (_build_plan), None: no build);
        # made anew when buffers are replaced
        self._graphs: dict = {}
        self._recorded = None  # the recorded launches of a step; rebuilt when buffers are replaced
        self._recorded_dt = None
        self._displacement = wp.zeros(2, dtype=float, device=dev)
        self._lists_valid = False
        self._steps_on_lists = 0  # physics steps run on the current neighbour lists
        self._list_span = 1  # steps the current lists' skins were sized for
        self._unsorted_builds = 0  # builds since the last one that sorted storage
        if int(config.sort_every) != config.sort_every or config.sort_every < 1:
            raise ValueError(f"sort_every must be an integer >= 1, got {config.sort_every!r}")
        self._listed_tool_speed = np.zeros(num_envs)  # the tools' speeds when they were built
        self.neighbor_builds = 0
        self.skip_quiet = (not self.device.is_cuda) if config.skip_quiet is None else bool(config.skip_quiet)
        self.grid = _CellGrid(num_envs, self.n_per_env, config.hash_grid_dim or (128 if self.device.is_cuda else 64),
                              dev)

        # per-environment material and gravity (host copies are the truth; devices get uploads)
        self.density = np.full(num_envs, 1500.0)
        self.friction_values = np.full(num_envs, 0.9)
        self.cohesion_values = np.full(num_envs, 0.1)
        self.gravity_values = np.full(num_envs, 1.625)
        self.friction = wp.zeros(num_envs, dtype=float, device=dev)
        self.cohesion = wp.zeros(num_envs, dtype=float, device=dev)
        self.gravity = wp.zeros(num_envs, dtype=wp.vec3, device=dev)
        self._upload_material()

        ny, nx = terrains[0].heights.shape
        self.t_nx, self.t_ny, self.t_cell = nx, ny, float(terrains[0].cell)
        self.terrains = list(terrains)
        self.heights = wp.zeros(num_envs * nx * ny, dtype=float, device=dev)
        self.t_origin = wp.zeros(num_envs, dtype=wp.vec2, device=dev)
        self._upload_terrains()

        # tools: a 2^3 placeholder grid until set_tools(); inactive tools do not collide
        self.tools: list[ToolGeometry | None] = [None] * num_envs
        self.tool_active = wp.zeros(num_envs, dtype=wp.int32, device=dev)
        # bounding sphere of each tool's grid (tool frame centre, radius), for adaptive neighbour lists
        self._tool_bounds = np.zeros((num_envs, 4))
        self._tool_reach = np.zeros(num_envs)
        self.s_dims = (2, 2, 2)
        self.sdf = wp.full(num_envs * 8, FAR, dtype=float, device=dev)
        self.s_origin = wp.zeros(num_envs, dtype=wp.vec3, device=dev)
        self.s_voxel = wp.ones(num_envs, dtype=float, device=dev)
        self._make_tool_inputs()
        # impulse and angular impulse on each tool, one buffer: one zeroing and one read per step
        self._tool_wrench = wp.zeros(2 * num_envs, dtype=wp.vec3, device=dev)
        self._launched_dt = None  # dt of a step launch_step() queued whose wrench is not read yet
        self.tool_impulse = self._tool_wrench[:num_envs]
        self.tool_angular_impulse = self._tool_wrench[num_envs:]

    # ------------------------------------------------------------------------------ set-up
    @property
    def particle_mass(self) -> np.ndarray:
        """(E,) kg per particle."""
        return self.density * (4.0 / 3.0) * np.pi * self.config.radius ** 3

    def _envs(self, env):
        return np.arange(self.num_envs) if env is None else np.atleast_1d(env)

    def set_material(self, density, friction, cohesion, env=None) -> None:
        """Per-particle mass from density (kg/m^3), static friction coefficient, cohesion (Bond number);
        for all environments (env=None; scalars or (E,) arrays) or the given ones."""
        envs = self._envs(env)
        density, friction, cohesion = (np.broadcast_to(np.asarray(a, dtype=np.float64), envs.shape)
                                       for a in (density, friction, cohesion))
        for name, value, lo in (("density", density, 1e-9), ("friction", friction, 0.0),
                                ("cohesion", cohesion, 0.0)):
            if not np.all(np.isfinite(value)) or np.any(value < lo):
                raise ValueError(f"{name} must be finite and >= {lo}, got {value}")
        self.density[envs] = density
        self.friction_values[envs] = friction
        self.cohesion_values[envs] = cohesion
        self._upload_material()
        self._wake(envs)

    def set_gravity(self, magnitude, env=None) -> None:
        envs = self._envs(env)
        magnitude = np.broadcast_to(np.asarray(magnitude, dtype=np.float64), envs.shape)
        if not np.all(np.isfinite(magnitude)) or np.any(magnitude < 0):
            raise ValueError(f"gravity magnitude must be finite and >= 0, got {magnitude}")
        self.gravity_values[envs] = magnitude
        self._upload_material()
        self._wake(envs)

    def _wake(self, envs) -> None:
        """Sleeping particles of these environments wake: what they rest on changed (material,
        gravity, terrain), and a quiet particle would not notice by itself."""
        zeros = wp.zeros(self.n_per_env, dtype=wp.int32, device=self.device)
        for e in envs:
            wp.copy(self.slow_substeps, zeros, dest_offset=int(e) * self.n_per_env, count=self.n_per_env)

    def _upload_material(self) -> None:
        self.inv_mass.assign(np.repeat(1.0 / self.particle_mass, self.n_per_env).astype(np.float32))
        self.friction.assign(self.friction_values.astype(np.float32))
        self.cohesion.assign(self.cohesion_values.astype(np.float32))
        g = np.zeros((self.num_envs, 3), dtype=np.float32)
        g[:, 2] = -self.gravity_values
        self.gravity.assign(g)

    def set_terrain(self, env: int, terrain: TerrainGrid) -> None:
        if terrain.heights.shape != (self.t_ny, self.t_nx) or float(terrain.cell) != self.t_cell:
            raise ValueError("all environments' terrains must share one grid shape and cell size")
        self.terrains[env] = terrain
        self._upload_terrains()
        self._wake([env])

    def _upload_terrains(self) -> None:
        self.heights.assign(np.concatenate([t.heights.astype(np.float32).ravel() for t in self.terrains]))
        self.t_origin.assign(np.array([t.origin for t in self.terrains], dtype=np.float32))

    def set_tool(self, env: int, tool: ToolGeometry | None) -> None:
        tools = list(self.tools)
        tools[env] = tool
        self.set_tools(tools)

    def set_tools(self, tools: list[ToolGeometry | None]) -> None:
        """One signed distance grid per environment (None: no tool). Grids are padded to one shape."""
        if len(tools) != self.num_envs:
            raise ValueError(f"need one tool per environment ({self.num_envs}), got {len(tools)}")
        self.tools = list(tools)
        present = [t for t in tools if t is not None]
        dims = tuple(np.max([t.values.shape for t in present], axis=0)) if present else (2, 2, 2)
        values = np.full((self.num_envs, *dims), FAR, dtype=np.float32)
        origin = np.zeros((self.num_envs, 3), dtype=np.float32)
        voxel = np.ones(self.num_envs, dtype=np.float32)
        active = np.zeros(self.num_envs, dtype=np.int32)
        self._tool_bounds[:] = 0.0
        for e, tool in enumerate(tools):
            if tool is None:
                continue
            sx, sy, sz = tool.values.shape
            half = 0.5 * tool.voxel * (np.array(tool.values.shape) - 1)
            self._tool_bounds[e] = [*(np.asarray(tool.origin) + half), np.linalg.norm(half)]
            # padding beyond the tool's own grid keeps FAR: no contact outside its bounds
            values[e, :sx, :sy, :sz] = tool.values
            origin[e] = tool.origin
            voxel[e] = tool.voxel
            active[e] = 1
        self.tool_bounds.assign(self._tool_bounds.astype(np.float32))
        # the farthest a point of the bounding sphere lies from the body origin
        self._tool_reach = np.linalg.norm(self._tool_bounds[:, :3], axis=1) + self._tool_bounds[:, 3]
        self._graphs, self._recorded = {}, None  # new buffers: the recorded steps would use the old ones
        if self.adaptive_lists:
            self._lists_valid = False  # their skins were sized for the old tools' reach
        self.s_dims = tuple(int(d) for d in dims)
        self.sdf = wp.array(values.ravel(), dtype=float, device=self.device)
        self.s_origin = wp.array(origin, dtype=wp.vec3, device=self.device)
        self.s_voxel = wp.array(voxel, dtype=float, device=self.device)
        self.tool_active = wp.array(active, dtype=wp.int32, device=self.device)

    def set_state(self, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """positions (E, N, 3) or (E*N, 3). Storage starts in this order (particle i in slot i, so
        per-slot arrays such as inv_mass may be edited by index until the first step sorts them)."""
        positions = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        if positions.shape[0] != self.num_envs * self.n_per_env:
            raise ValueError(f"expected {self.num_envs * self.n_per_env} positions, got {positions.shape[0]}")
        self.x.assign(positions)
        self.x_prev.assign(positions)
        vel = np.zeros_like(positions) if velocities is None else np.asarray(velocities, np.float32).reshape(-1, 3)
        self.v.assign(vel)
        self.slow_substeps.zero_()
        self.particle_id.assign(np.arange(positions.shape[0], dtype=np.int32))
        self._stored_in_order = True
        self._lists_valid = False
        self._counts_valid = False

    def set_env_state(self, env: int, positions: np.ndarray, velocities: np.ndarray | None = None) -> None:
        """Replace one environment's particles (N, 3), leaving the others untouched."""
        positions = np.asarray(positions, dtype=np.float32).reshape(-1, 3)
        if positions.shape[0] != self.n_per_env:
            raise ValueError(f"expected {self.n_per_env} positions, got {positions.shape[0]}")
        vel = np.zeros_like(positions) if velocities is None else np.asarray(velocities, np.float32).reshape(-1, 3)
        offset = env * self.n_per_env
        for dest, src in ((self.x, positions), (self.x_prev, positions), (self.v, vel)):
            wp.copy(dest, wp.array(src, dtype=wp.vec3, device=self.device), dest_offset=offset,
                    count=self.n_per_env)
        self._wake([env])
        # the environment's slots in the given order again (environments never mix: each keeps its block)
        ids = np.arange(offset, offset + self.n_per_env, dtype=np.int32)
        wp.copy(self.particle_id, wp.array(ids, dtype=wp.int32, device=self.device), dest_offset=offset,
                count=self.n_per_env)
        self._lists_valid = False
        self._counts_valid = False

    def _in_particle_order(self, stored: wp.array, start: int = 0, count: int | None = None) -> np.ndarray:
        """A per-particle array's slots [start, start + count) (whole environments), by particle index."""
        count = stored.shape[0] - start if count is None else count
        values = stored[start:start + count].numpy()
        if self._stored_in_order:
            return values
        ordered = np.empty_like(values)
        ordered[self.particle_id[start:start + count].numpy() - start] = values
        return ordered

    def positions(self) -> np.ndarray:
        return self._in_particle_order(self.x).reshape(self.num_envs, self.n_per_env, 3)

    def env_positions(self, env: int) -> np.ndarray:
        """(N, 3) positions of one environment (copies only that slice off the device)."""
        return self._in_particle_order(self.x, env * self.n_per_env, self.n_per_env)

    def env_velocities(self, env: int) -> np.ndarray:
        return self._in_particle_order(self.v, env * self.n_per_env, self.n_per_env)

    def velocities(self) -> np.ndarray:
        return self._in_particle_order(self.v).reshape(self.num_envs, self.n_per_env, 3)

    def count_fast(self, envs, speed: float) -> tuple[np.ndarray, np.ndarray]:
        """For each of envs (a sequence of environment indices): how many of its particles are faster
        than speed now, and how many have been at any call since clear_fast(env) (each particle once).
        Computed on the device in one launch: two integers an environment come back, not the
        velocities (which, read every control step, took most of a 16 x 100k environment's step),
        and in one copy for all of them (one per environment cost 16 waits a control step)."""
        envs = np.asarray(envs, dtype=np.int32).reshape(-1)
        if envs.size == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        if envs.min() < 0 or envs.max() >= self.num_envs or np.unique(envs).size != envs.size:
            raise ValueError(f"count_fast needs distinct environments in [0, {self.num_envs}), got {envs.tolist()}")
        counts = wp.zeros(2 * envs.size, dtype=wp.int32, device=self.device)
        wp.launch(_mark_fast, (envs.size, self.n_per_env),
                  [self.v, self.particle_id, wp.array(envs, dtype=wp.int32, device=self.device), self.n_per_env,
                   float(speed) ** 2, self._fast_marked, counts], device=self.device)
        now, new = counts.numpy().reshape(-1, 2).astype(np.int64).T
        self._fast_ever[envs] += new
        return now, self._fast_ever[envs].copy()

    def clear_fast(self, env: int) -> None:
        """Forget which of env's particles count_fast has seen fast."""
        env = int(env)
        self._fast_marked[env * self.n_per_env:(env + 1) * self.n_per_env].zero_()
        self._fast_ever[env] = 0

    # ------------------------------------------------------------------------------ stepping
    def step(self, dt: float, tool_poses: list | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Advance dt (one physics step) in `substeps` substeps.

        tool_poses: per environment (position (3,), quaternion xyzw (4,), linear velocity (3,),
        angular velocity (3,), center of mass (3,)), all world frame, at the start of the step; the
        tool moves on with that velocity during the step. Returns (force (E, 3), torque (E, 3)): the
        mean wrench the particles applied to each tool over the step, world frame, torque about the
        tool's center of mass.
        """
        self.launch_step(dt, tool_poses)
        return self.step_wrench()

    def launch_step(self, dt: float, tool_poses: list | None = None) -> None:
        """step() without its wait: on CUDA this returns once the step is queued on the device, so the
        host can work (the arms' controllers) while it runs; step_wrench() then waits for its wrench.
        Anything else that reads the particles also waits for the queued step (one stream)."""
        if self._launched_dt is not None:
            # the last step's wrench would be lost, and its tool inputs are copied from a pinned host
            # buffer that refilling before the device has read it would race
            raise RuntimeError("launch_step() twice without step_wrench() in between")
        if tool_poses is not None:  # one host -> device copy into fixed buffers (graph-safe)
            self._pack_tool_inputs(tool_poses)
            wp.copy(self._tool_inputs, self._tool_inputs_host)
        self.advance(dt)
        self._launched_dt = float(dt)

    def step_wrench(self) -> tuple[np.ndarray, np.ndarray]:
        """The wrench of the step launch_step() queued (step()'s return value), after it has run."""
        if self._launched_dt is None:
            raise RuntimeError("step_wrench() needs launch_step() first")
        wrench = self._tool_wrench.numpy().astype(np.float64) / self._launched_dt
        self._launched_dt = None
        return wrench[:self.num_envs], wrench[self.num_envs:]

    def advance(self, dt: float) -> None:
        """One physics step with the tool inputs of the last step() and nothing read back: what step()
        launches (benchmarks time the device's own rate with it)."""
        if not self._counts_valid:
            self._count_contacts(dt)
        build = self._build_plan(self._build_span(dt))
        if self._use_graph(dt):
            graph = self._graphs.get((dt, build))
            if graph is None:
                with wp.ScopedCapture(device=self.device) as capture:
                    self._device_step(dt, build)
                graph = self._graphs[(dt, build)] = capture.graph
            wp.capture_launch(graph)
        else:
            self._device_step(dt, build)
        if build is not None:
            self._lists_built(build)
        self._steps_on_lists += 1

    def unlisted_contacts(self) -> int:
        """Particle pairs in contact reach (touching or within the cohesion range) in the current state
        that the current neighbour lists miss: what the next substep would not see. A check of the
        lists' skins by a query of their own, for tests and benchmarks."""
        cfg = self.config
        if not self._lists_valid:
            return 0
        interaction = self._interaction_dist
        # the grid's contents matter only while lists are built: it can serve the check in between
        self.grid.build(self.x, interaction)
        result = wp.zeros(1, dtype=wp.int32, device=self.device)
        wp.launch(_unlisted_contacts, self.num_envs * self.n_per_env,
                  [*self.grid.query_args(), self.x, interaction, self.neighbors, self.neighbor_count,
                   self.extra_count, cfg.max_neighbors, self.extra_slots, result], device=self.device)
        return int(result.numpy()[0])

    @property
    def _interaction_dist(self) -> float:
        """Centre distance within which two particles interact: contact plus the cohesion range."""
        return 2.0 * self.config.radius + self.config.cohesion_range * self.config.radius

    def lost_neighbors(self) -> int:
        """Pairs dropped from full neighbour lists since the solver was made (should stay 0)."""
        return int(self._lost_neighbors.numpy()[0])

    def _use_graph(self, dt: float) -> bool:
        """CUDA graph capture of a whole physics step: one launch instead of ~60 (small environments
        are launch-bound). Whether a step builds neighbour lists is decided on the host before it
        (_build_span), so nothing inside a step needs a host decision."""
        return self.device.is_cuda and self.config.cuda_graph

    def _contact_args(self, h: float, counts_prev, counts) -> list:
        """_particle_contacts' arguments: it reads the contact counts of the previous iteration from
        counts_prev and writes this iteration's to counts."""
        cfg = self.config
        return [self.neighbors, self.neighbor_count, self.extra_count, cfg.max_neighbors, self.extra_slots,
                self.x, self.x_prev, self.inv_mass,
                counts_prev, self.friction, self.cohesion, self.gravity, h * h / cfg.iterations,
                self.n_per_env, cfg.radius,
                cfg.cohesion_range * cfg.radius, cfg.kinetic_friction_ratio, cfg.relaxation,
                cfg.shock_propagation, self.quiet, self.delta, counts]

    def _count_contacts(self, dt: float) -> None:
        """New state: count contacts before the first solve, so that it averages like the others
        (with no counts, every contact would apply in full and the pile would jolt)."""
        cfg = self.config
        build = self._build_plan(self._build_span(dt, force=True))
        self._tool_poses(dt)  # the lists' skins need the tools' reach
        self._build_lists(dt, build)
        self._lists_built(build)
        # into the buffer the first solve reads (the counts do not depend on what they overwrite;
        # the corrections, which do, are discarded); every particle counts, none is quiet yet
        self.quiet.zero_()
        args = self._contact_args(dt / cfg.substeps, self.counts_prev, self.counts_prev)
        wp.launch(_particle_contacts, self.num_envs * self.n_per_env, args, device=self.device)
        self._counts_valid = True

    def _device_step(self, dt: float, build: tuple | None) -> None:
        """Everything one physics step does on the device (no host reads: capturable). The ~60
        kernel launches of a step are recorded once with their packed arguments and replayed: packing
        arguments costs about 0.1 ms per launch in Python, more than the kernels of a small pile."""
        self._tool_wrench.zero_()
        self._tool_poses(dt)
        if build is not None:
            self._build_lists(dt, build)
        if self._recorded is None or self._recorded_dt != dt:
            self._recorded = self._record_step(dt)
            self._recorded_dt = dt
        for launch in self._recorded:
            launch.launch()
        end_counts, end_prev = self._end_counts
        if end_prev is not self.counts_prev:  # odd number of iterations: put the latest counts back
            wp.copy(self.counts_prev, end_prev)

    def _tool_poses(self, dt: float) -> None:
        """The substeps' tool poses from the last tool inputs (capturable)."""
        wp.launch(_tool_substep_poses, self.num_envs * self.config.substeps,
                  [self.tool_state, self.tool_bounds, dt, self.config.substeps, self.tool_pos, self.tool_rot,
                   self.tool_com, self.tool_lin_vel, self.tool_ang_vel, self.tool_sphere], device=self.device)

    def _record_step(self, dt: float) -> list:
        """The launches of one physics step, each bound to its buffers (the count buffers swap at
        every iteration; an even number of iterations per step leaves them where they started)."""
        cfg = self.config
        h = dt / cfg.substeps
        max_disp = min(cfg.max_speed * h, 0.9 * cfg.radius)
        n = self.num_envs * self.n_per_env
        counts, counts_prev = self.counts, self.counts_prev
        launches = []

        def record(kernel, args):
            launches.append(wp.launch(kernel, n, args, device=self.device, record_cmd=True))

        for sub in range(cfg.substeps):
            if self.skip_quiet:
                record(_mark_quiet, [self.neighbors, self.neighbor_count, self.extra_count, cfg.max_neighbors,
                                     self.extra_slots, self.slow_substeps, cfg.sleep_substeps, self.quiet])
            record(_predict, [self.x, self.v, self.x_prev, self.dx, self.inv_mass, self.gravity, self.n_per_env, h,
                              max_disp])
            for it in range(cfg.iterations):
                record(_particle_contacts, self._contact_args(h, counts_prev, counts))
                counts, counts_prev = counts_prev, counts
                record(_shape_contacts,
                       [self.x, self.x_prev, self.inv_mass, self.friction, self.n_per_env, cfg.radius,
                        cfg.kinetic_friction_ratio, h, self.heights, self.t_nx, self.t_ny, self.t_origin, self.t_cell,
                        wp.vec3(*self.pedestal.center), wp.vec3(*self.pedestal.half_extents), self.tool_active, sub,
                        cfg.substeps, self.tool_pos, self.tool_rot, self.tool_lin_vel, self.tool_ang_vel,
                        self.tool_com, self.sdf, *self.s_dims, self.s_origin, self.s_voxel, self.tool_impulse,
                        self.tool_angular_impulse, self.touches_tool, self.dx, self.delta, self.quiet,
                        self.sleep_path, it, self.slow_substeps, int(self.skip_quiet), cfg.sleep_substeps - 1])
            record(_update_velocities, [self.x, self.x_prev, self.v, self.dx, self.inv_mass, counts_prev,
                                        self.touches_tool, self.gravity, self.n_per_env, h, cfg.sleep_threshold,
                                        cfg.sleep_substeps, self.slow_substeps, cfg.max_speed, self.quiet])
        # where the latest counts are after a whole step (the next step reads self.counts_prev)
        self._end_counts = (counts, counts_prev)
        return launches

    def _build_span(self, dt: float, force: bool = False) -> int:
        """Decided on the host before each step: 0 if the step keeps the current neighbour lists, else
        the number of steps the lists it builds must serve (their skins are sized for that).

        Adaptive lists serve neighbor_steps steps, with two guards on the tools, whose speeds the host
        knows: lists serve one step only while a tool is fast enough that its part of the skins over
        more steps would exceed the fixed skin (neighbor_margin radii; wider skins hold many more
        pairs), and they are rebuilt early once a tool is more than a quarter faster than at the
        build (its part of the skins was sized for the speed then)."""
        cfg = self.config
        if not self.adaptive_lists:
            return 1 if force or self._fixed_lists_due(dt) else 0
        tool_speed = self._tool_input_views["tool_speed"][:, 0]
        if (not force and self._lists_valid and self._steps_on_lists < self._list_span
                and np.all(tool_speed <= 1.25 * self._listed_tool_speed + 1e-3)):
            return 0
        span = cfg.neighbor_steps
        if cfg.adaptive_speed_factor * span * dt * tool_speed.max() > cfg.neighbor_margin * cfg.radius:
            span = 1
        return span

    def _fixed_lists_due(self, dt: float) -> bool:
        cfg = self.config
        if not self._lists_valid or cfg.neighbor_rebuild == "always":
            return True
        # "auto" with the fixed skin: only once a pair may have closed half the skin by the step's end
        self._displacement.zero_()
        wp.launch(_max_displacement, self.num_envs * self.n_per_env,
                  [self.x, self.x_listed, self.v, self._displacement], device=self.device)
        moved, fastest = self._displacement.numpy()
        return moved + 2.0 * fastest * dt >= 0.5 * cfg.neighbor_margin * cfg.radius

    def _build_plan(self, span: int) -> tuple | None:
        """None if the step builds no lists, else (span, sort, keep): the steps the lists serve,
        whether the build sorts storage, whether resting particles keep their lists (not at a
        sorting build, which renumbers them, nor at the first build of new state or tools)."""
        if not span:
            return None
        cfg = self.config
        keeping = self.adaptive_lists and cfg.keep_resting_lists
        sort = cfg.spatial_sort and (not keeping or not self._lists_valid
                                     or self._unsorted_builds + 1 >= cfg.sort_every)
        return span, sort, keeping and self._lists_valid and not sort

    def _build_lists(self, dt: float, build: tuple) -> None:
        """The device work of a list build (capturable); _lists_built() does the host's bookkeeping."""
        cfg = self.config
        span, sort, keep = build
        interaction_dist = self._interaction_dist
        if self.adaptive_lists:
            self._build_neighbor_lists(interaction_dist + cfg.adaptive_skin_floor * cfg.radius,
                                       cfg.adaptive_speed_factor * span * dt, sort, keep)
        else:
            self._build_neighbor_lists(interaction_dist + cfg.neighbor_margin * cfg.radius, 0.0, sort, False)

    def _lists_built(self, build: tuple) -> None:
        # host bookkeeping of every build, captured or not (a replayed graph runs no Python)
        span, sort, _ = build
        if sort:
            self._stored_in_order = False
            self._unsorted_builds = 0
        else:
            self._unsorted_builds += 1
        self._listed_tool_speed = self._tool_input_views["tool_speed"][:, 0].copy()
        self._lists_valid = True
        self._list_span = span
        self._steps_on_lists = 0
        self.neighbor_builds += 1

    def _build_neighbor_lists(self, base: float, speed_dt: float, sort: bool, keep: bool) -> None:
        """base: the list radius of a fixed skin, or of a resting pair; speed_dt > 0: adaptive lists
        (per-pair skins growing with speed_dt x approach speed); sort: storage into cell order first;
        keep: resting particles keep their lists (adaptive lists only)."""
        cfg = self.config
        n = self.num_envs * self.n_per_env
        self.grid.build(self.x, base * cfg.grid_cell_ratio)
        if sort:
            self._sort_particles()
        if speed_dt > 0.0:
            near_tool = 4.0 * base  # a few diameters beyond the tool's bounding sphere (plus its motion)
            wp.launch(_approach_speeds, n, [self.x, self.v, self.n_per_env, self.tool_active, self.tool_sphere,
                                            self.tool_speed, near_tool, base, speed_dt, self.tool_part,
                                            self.approach, self.query_radius, int(keep), self.slow_substeps,
                                            cfg.sleep_substeps, self.x_listed, cfg.keep_drift * cfg.radius,
                                            self.neighbors, self.neighbor_count, self.extra_count,
                                            cfg.max_neighbors, self.extra_slots, self.keep], device=self.device)
            self.extra_count.zero_()
        wp.launch(_build_neighbors, n, [*self.grid.query_args(), self.x, self.v, base, speed_dt, self.tool_part,
                                        self.approach, self.query_radius, cfg.max_neighbors, self.extra_slots,
                                        self.neighbors, self.neighbor_count, self.extra_count,
                                        self._lost_neighbors, self.keep, self.x_listed], device=self.device)
        if speed_dt > 0.0:
            wp.launch(_sort_extra_slots, n, [self.neighbors, self.extra_count, cfg.max_neighbors, self.extra_slots],
                      device=self.device)

    def _sort_particles(self) -> None:
        """Storage into the order of the cell grid just built (GranularConfig.spatial_sort). What a
        particle carries between steps moves with it; x_prev, dx, delta and touches_tool are rewritten
        within every substep before they are read. Called at a step's start (capturable)."""
        stored = (self.x, self.v, self.inv_mass, self.counts_prev, self.slow_substeps, self.particle_id,
                  self.sleep_path)
        wp.launch(_gather_particles, self.num_envs * self.n_per_env,
                  [self.grid.sorted_ids, *stored, *self._gathered, self.config.iterations], device=self.device)
        for dest, src in zip(stored, self._gathered):
            wp.copy(dest, src)

    def _make_tool_inputs(self) -> None:
        """What the kernels need of the tools each step. The host sends, by one copy from pinned memory
        into one device buffer, each tool's state at the step's start (16 floats) and the fastest
        speed of a point in it (adaptive neighbour lists; the host decides list builds by it too);
        the step's first kernel (_tool_substep_poses) derives the substeps' poses from them. Done on
        the host in numpy, that cost 0.3 ms a step for 16 tools on a 2-core CPU, during which the
        device waits (a step needs the tools' poses, and the next pose the last step's wrench):
        16 envs x 100k on an H200 ran 1.0 ms a step slower than its device alone, now 0.4 ms."""
        e, subs, dev = self.num_envs, self.config.substeps, self.device
        self._tool_inputs = wp.zeros(e * 17, dtype=float, device=dev)
        self._tool_inputs_host = wp.zeros(e * 17, dtype=float, device="cpu", pinned=dev.is_cuda)
        # views: of the device buffer for the kernels, of the host buffer for packing
        self.tool_state, self.tool_speed = self._tool_inputs[:e * 16], self._tool_inputs[e * 16:]
        host = self._tool_inputs_host.numpy()
        self._tool_input_views = {"tool_state": host[:e * 16].reshape(e, 16), "tool_speed": host[e * 16:].reshape(e, 1)}
        self._tool_input_views["tool_state"][:, 6] = 1.0  # identity until a pose arrives
        wp.copy(self._tool_inputs, self._tool_inputs_host)
        self.tool_bounds = wp.zeros(e, dtype=wp.vec4, device=dev)
        self.tool_pos = wp.zeros(e * subs, dtype=wp.vec3, device=dev)
        self.tool_rot = wp.array(np.tile([0.0, 0.0, 0.0, 1.0], (e * subs, 1)), dtype=wp.quat, device=dev)
        self.tool_com = wp.zeros(e * subs, dtype=wp.vec3, device=dev)
        self.tool_lin_vel = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.tool_ang_vel = wp.zeros(e, dtype=wp.vec3, device=dev)
        self.tool_sphere = wp.zeros(e, dtype=wp.vec4, device=dev)

    def _pack_tool_inputs(self, tool_poses) -> None:
        """Fills the pinned host buffer from the tool poses at the start of the step (the previous
        step's copy has finished: the wrench read at its end waited for the device)."""
        if len(tool_poses) != self.num_envs:
            raise ValueError(f"need one tool pose (or None) per environment ({self.num_envs}), got {len(tool_poses)}")
        state = self._tool_input_views["tool_state"]
        if all(pose is not None for pose in tool_poses):
            try:  # 1-D arrays (what Simulation sends) join without a ravel each
                flat = np.concatenate([a for pose in tool_poses for a in pose])
            except ValueError:
                flat = np.concatenate([np.ravel(a) for pose in tool_poses for a in pose])
            if flat.shape != (self.num_envs * 16,):
                raise ValueError(f"a tool pose is position (3), quaternion (4), velocities (3, 3), COM (3): "
                                 f"got {flat.size // self.num_envs} numbers an environment")
            state[:] = flat.reshape(self.num_envs, 16)
        else:  # no pose: at rest at the origin, identity rotation
            for e, pose in enumerate(tool_poses):
                state[e] = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, *[0.0] * 9) if pose is None else \
                    np.concatenate([np.ravel(a) for a in pose])
        # the fastest point of the tool's bounding sphere (a rotation keeps the centre's distance from
        # the body origin: no rotation needed); 0 where there is no tool
        v, w = state[:, 7:10], state[:, 10:13]
        speed = np.sqrt((v * v).sum(axis=1)) + np.sqrt((w * w).sum(axis=1)) * self._tool_reach
        if not all(pose is not None and tool is not None for pose, tool in zip(tool_poses, self.tools)):
            speed[[pose is None or tool is None for pose, tool in zip(tool_poses, self.tools)]] = 0.0
        self._tool_input_views["tool_speed"][:, 0] = speed
