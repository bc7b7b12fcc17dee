"""Neighbour (Verlet) lists: the kernels that build them from the cell grid (fixed or adaptive, per-pair
skins), and NeighbourLists, GranularSolver's part that decides when to build them and builds them."""

from __future__ import annotations

import numpy as np
import warp as wp

from regolith_sim.granular.grid import _cell_coord, _cell_index, _CellGrid, _gather_particles

# this file's kernels and functions join the package's one Warp module (see __init__)
MODULE = __package__


@wp.kernel(module=MODULE)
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


@wp.kernel(module=MODULE)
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


@wp.kernel(module=MODULE)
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


@wp.func(module=MODULE)
def _list_slot(k: int, own: int, max_neighbors: int):
    """Slot of a particle's k-th listed neighbour: its own query's first, then the extra slots
    (after max_neighbors) that faster partners entered."""
    if k < own:
        return k
    return max_neighbors + k - own


@wp.kernel(module=MODULE)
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


@wp.kernel(module=MODULE)
def _max_displacement(x: wp.array(dtype=wp.vec3), x_listed: wp.array(dtype=wp.vec3),
                      v: wp.array(dtype=wp.vec3), result: wp.array(dtype=float)):
    i = wp.tid()
    wp.atomic_max(result, 0, wp.length(x[i] - x_listed[i]))
    wp.atomic_max(result, 1, wp.length(v[i]))


class NeighbourLists:
    """GranularSolver's neighbour-list builds (a mixin: it works on the solver's arrays and config)."""

    def _make_lists(self, n: int) -> None:
        """The neighbour lists' buffers and bookkeeping, the cell grid and the spatial sort's buffers."""
        config, dev, num_envs = self.config, self.device, self.num_envs
        if config.neighbor_rebuild not in ("auto", "always", "adaptive"):
            raise ValueError("neighbor_rebuild must be 'auto', 'always' or 'adaptive', "
                             f"got {config.neighbor_rebuild!r}")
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
        self._displacement = wp.zeros(2, dtype=float, device=dev)
        self._lists_valid = False
        self._steps_on_lists = 0  # physics steps run on the current neighbour lists
        self._list_span = 1  # steps the current lists' skins were sized for
        self._unsorted_builds = 0  # builds since the last one that sorted storage
        if int(config.sort_every) != config.sort_every or config.sort_every < 1:
            raise ValueError(f"sort_every must be an integer >= 1, got {config.sort_every!r}")
        self._listed_tool_speed = np.zeros(num_envs)  # the tools' speeds when they were built
        self.neighbor_builds = 0
        self.grid = _CellGrid(num_envs, self.n_per_env, config.hash_grid_dim or (128 if self.device.is_cuda else 64),
                              dev)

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
