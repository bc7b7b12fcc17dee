"""GranularSolver: the particles of many environments and their physics step (see the package's docstring)."""

from __future__ import annotations

import numpy as np
import warp as wp

from regolith_sim.granular.config import FAR, GranularConfig, Pedestal, TerrainGrid, ToolGeometry
from regolith_sim.granular.contacts import _mark_quiet, _particle_contacts, _shape_contacts
from regolith_sim.granular.integration import _mark_fast, _predict, _update_velocities
from regolith_sim.granular.neighbours import NeighbourLists
from regolith_sim.granular.tools import ToolInputs


class GranularSolver(NeighbourLists, ToolInputs):
    """Particles of `num_envs` environments, stepped together; CPU and CUDA with the same code.

    Set-up, state and the physics step are here; the neighbour-list builds (NeighbourLists,
    neighbours.py) and the tools' inputs (ToolInputs, tools.py) are mixed in and share its arrays."""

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
        self._make_lists(n)
        self.touches_tool = wp.zeros(n, dtype=wp.int32, device=dev)
        self.slow_substeps = wp.zeros(n, dtype=wp.int32, device=dev)   # toward sleep_substeps
        self.quiet = wp.zeros(n, dtype=wp.int32, device=dev)  # skipped this substep (skip_quiet)
        self._fast_marked = wp.zeros(n, dtype=wp.int32, device=dev)  # by particle index (count_fast)
        self._fast_ever = np.zeros(num_envs, dtype=np.int64)
        # where each particle stood after each iteration of the last substep it was solved in,
        # relative to x_prev: a quiet particle's neighbours see it go the same way again (entry
        # iteration * n + i)
        self.sleep_path = wp.zeros(n * config.iterations, dtype=wp.vec3, device=dev)
        self._counts_valid = False  # contact counts of the previous iteration (Jacobi averaging)
        # the captured physics steps (CUDA), by (dt, its list build's plan (_build_plan), None: no build);
        # made anew when buffers are replaced
        self._graphs: dict = {}
        self._recorded = None  # the recorded launches of a step; rebuilt when buffers are replaced
        self._recorded_dt = None
        self.skip_quiet = (not self.device.is_cuda) if config.skip_quiet is None else bool(config.skip_quiet)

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
