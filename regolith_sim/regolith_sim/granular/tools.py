"""The kinematic tools: their signed distance grids, the inputs the host sends each step, and the
kernel that moves them through the substeps."""

from __future__ import annotations

import numpy as np
import warp as wp

from regolith_sim.granular.config import FAR, ToolGeometry

# this file's kernels and functions join the package's one Warp module (see __init__)
MODULE = __package__


@wp.kernel(module=MODULE)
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


class ToolInputs:
    """GranularSolver's tools (a mixin: it works on the solver's arrays and config)."""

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

    def _tool_poses(self, dt: float) -> None:
        """The substeps' tool poses from the last tool inputs (capturable)."""
        wp.launch(_tool_substep_poses, self.num_envs * self.config.substeps,
                  [self.tool_state, self.tool_bounds, dt, self.config.substeps, self.tool_pos, self.tool_rot,
                   self.tool_com, self.tool_lin_vel, self.tool_ang_vel, self.tool_sphere], device=self.device)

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
