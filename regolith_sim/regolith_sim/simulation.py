"""The excavation simulation: E Pandas (MuJoCo, CPU) digging E regolith piles (Warp, one solver).

Per physics step (250 Hz) and environment:
  1. the tool's pose and velocity are read from MuJoCo,
  2. the particles of all environments advance one step together, the tool moving with that
     velocity during the substeps; the solver returns the wrench the particles applied to each tool,
  3. that wrench is applied to the tool body, and MuJoCo steps the arm with the commanded torques,
so the arm feels the dig in its joint torques one step after the particles felt the tool.

This class owns physics state only; episodes (seeds, rewards, metrics) live in `task.py`.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from regolith_sim.arm import ArmConfig, ArmPhysics, ToolBody
from regolith_sim.granular import GranularConfig, GranularSolver, Pedestal, TerrainGrid, ToolGeometry


@dataclasses.dataclass(frozen=True)
class SimConfig:
    num_envs: int = 1
    physics_rate_hz: float = 250.0
    arm: ArmConfig = ArmConfig()
    granular: GranularConfig = GranularConfig()
    device: str | None = None  # Warp device of the particles: None = Warp's default ("cuda:0" if any)

    def __post_init__(self):
        if self.arm.physics_rate_hz != self.physics_rate_hz:
            object.__setattr__(self, "arm", dataclasses.replace(self.arm, physics_rate_hz=self.physics_rate_hz))


@dataclasses.dataclass
class EnvTool:
    """What one environment needs of its tool: the rigid body for MuJoCo and the SDF for the particles."""

    body: ToolBody
    geometry: ToolGeometry
    tool_center_point: np.ndarray  # flange frame


class ExcavationSim:
    def __init__(self, config: SimConfig, terrains: list[TerrainGrid], tools: list[EnvTool | None]):
        if len(terrains) != config.num_envs or len(tools) != config.num_envs:
            raise ValueError(f"need {config.num_envs} terrains and tools, got {len(terrains)} and {len(tools)}")
        self.config = config
        self.dt = 1.0 / config.physics_rate_hz
        ground = -config.arm.pedestal_height
        half = config.arm.pedestal_half_width
        self.pedestal = Pedestal(center=(0.0, 0.0, ground / 2), half_extents=(half, half, -ground / 2))
        self.granular = GranularSolver(config.granular, config.num_envs, terrains, self.pedestal, config.device)
        self.arms: list[ArmPhysics] = [None] * config.num_envs
        self.tools: list[EnvTool | None] = [None] * config.num_envs
        for env, (tool, terrain) in enumerate(zip(tools, terrains)):
            self.configure(env, tool, terrain)
        self.last_tool_wrench = np.zeros((config.num_envs, 6))
        self._particles_stepped = False  # between step_particles and step_arms

    @property
    def num_envs(self) -> int:
        return self.config.num_envs

    # ------------------------------------------------------------------------------ set-up
    def configure(self, env: int, tool: EnvTool | None, terrain: TerrainGrid, hfield=None) -> None:
        """Mount a tool and lay a terrain in one environment. This rebuilds its MuJoCo model (the
        tool's inertia and the terrain heightfield are part of it); `hfield` (an object with
        add_to_spec(spec, name), e.g. procedural.Terrain.to_mujoco_hfield()) makes the terrain rigid
        ground for the arm and tool too, else MuJoCo has a flat floor at the pedestal's foot."""
        arm_config = dataclasses.replace(self.config.arm, floor=hfield is None)
        self.arms[env] = ArmPhysics(arm_config, tool=None if tool is None else tool.body, terrain=hfield)
        self.tools[env] = tool
        self.granular.set_tool(env, None if tool is None else tool.geometry)
        self.granular.set_terrain(env, terrain)

    def set_gravity(self, env: int, magnitude: float) -> None:
        self.arms[env].set_gravity(magnitude)
        self.granular.set_gravity(magnitude, env=env)

    # ------------------------------------------------------------------------------ stepping
    def tool_state(self, env: int):
        """World pose (position, xyzw quaternion), velocity (linear, angular) and COM of the tool body."""
        arm = self.arms[env]
        body = arm._tool_body
        pos = arm.data.xpos[body].copy()
        w, x, y, z = arm.data.xquat[body]
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(arm.model, arm.data, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)
        return pos, np.array([x, y, z, w]), vel[3:].copy(), vel[:3].copy(), arm.data.xipos[body].copy()

    def step(self, torques: np.ndarray) -> None:
        """One physics step of every environment with commanded joint torques (E, 7)."""
        self.step_particles()
        self.step_arms(torques)

    def step_particles(self) -> None:
        """The first half of a step (1. and 2.): it needs no torques, so a lockstep simulator runs it
        while the controller computes them. step_arms(torques) completes the step. On CUDA it only
        queues the particles' step: the host is free until step_arms waits for its wrench."""
        if self._particles_stepped:
            # a reset between the halves (the simulator node starts over from the new state): the
            # abandoned step's wrench belongs to no arm step
            self.granular.step_wrench()
        poses = [self.tool_state(e) if self.tools[e] is not None else None for e in range(self.num_envs)]
        self.granular.launch_step(self.dt, poses)
        self._particles_stepped = True

    def step_arms(self, torques: np.ndarray) -> None:
        """The second half of a step (3.), after step_particles."""
        if not self._particles_stepped:
            raise RuntimeError("step_arms() needs step_particles() first (or use step())")
        torques = np.asarray(torques, dtype=np.float64).reshape(self.num_envs, 7)
        force, torque = self.granular.step_wrench()
        self._particles_stepped = False
        for e, arm in enumerate(self.arms):
            if self.tools[e] is not None:
                arm.set_tool_wrench(force[e], torque[e])
            arm.step(torques[e])
        self.last_tool_wrench[:, :3] = force
        self.last_tool_wrench[:, 3:] = torque

    # ------------------------------------------------------------------------------ state
    def tool_center_point(self, env: int) -> np.ndarray:
        """World position of the tool center point (the flange when there is no tool)."""
        p, R = self.arms[env].flange_pose()
        tool = self.tools[env]
        return p if tool is None else p + R @ tool.tool_center_point
