"""The simulator node's session: one environment of an ExcavationTask stepped by the controller's
effort commands, and what is due after each physics step. No ROS here (the node translates).

- Sim time is monotonic across episodes (regolith_sim.loop.EpisodeClock): each episode's MuJoCo
  clock restarts at 0, and it starts one control period after the previous one's end, on a tick.
- After each physics step (StepOutputs): the tool wrench always; the task's reward terms at the end
  of each 50 Hz control step; a cloud every cloud period of episode time and at each particle-cache
  refresh and the episode's end (one cloud per stamp: the states the metrics read, so that a
  recording gives the same metrics); metrics every metrics period, and at the episode's end the
  final ones with the next episode's seed (none after the last of `episodes`, 0: no last).
- The safe hold (hold_torque) and the stepping profile (StepProfile) and log lines.

    session = SimulationSession(task, SessionConfig(...))
    info = session.start_episode(session.auto_seed(), tool, terrain)
    t_ns = session.now_ns()              # publish the state stamped t_ns
    session.loop.begin_physics_step()    # the particles' half, while the command is waited for
    out = session.step(tau)              # the arms' half and what is due
"""

from __future__ import annotations

import dataclasses

import numpy as np

from regolith_sim.granular import GranularConfig
from regolith_sim.loop import ControlLoop, EpisodeClock, Every
from regolith_sim.simulation import SimConfig
from regolith_sim.task import TaskConfig, episode_seed

HOLD_DAMPING_SHARE = 0.5  # of a joint's inertia per physics step: the hold's damping at most


@dataclasses.dataclass(frozen=True)
class SessionConfig:
    """The session's part of the node's SimulatorConfig."""

    cloud_period: float  # s of episode time (1 / pointcloud_rate)
    metrics_period: float  # s of episode time (1 / metrics_rate)
    episodes: int = 0  # stop after this many; 0: until stopped
    seed: int = 0  # episode e gets episode_seed(seed, 0, e); < 0: a fresh one per episode
    hold_damping: float = 5.0  # Nm s/rad of the safe hold (at most HOLD_DAMPING_SHARE of the inertia a step)


def configs(c) -> tuple[TaskConfig, SimConfig, SessionConfig]:
    """The task's, the simulation's and the session's configs of the simulator node's parameters
    (a regolith_sim.nodes.parameters.SimulatorConfig: one environment)."""
    granular = GranularConfig(particles_per_env=c.particles, substeps=c.substeps, iterations=c.iterations)
    task = TaskConfig(episode_duration=c.episode_duration, terrain_pool=tuple(c.terrain_pool), flat=c.flat_terrain,
                      randomize_material=c.randomize_material, particle_term_interval=c.particle_term_interval)
    sim = SimConfig(num_envs=1, physics_rate_hz=c.physics_rate_hz, granular=granular, device=c.device or None)
    arm = dataclasses.replace(sim.arm, robot_compensates_gravity=c.robot_compensates_gravity)
    sim = dataclasses.replace(sim, arm=arm)
    session = SessionConfig(cloud_period=1.0 / c.pointcloud_rate, metrics_period=1.0 / c.metrics_rate,
                            episodes=c.episodes, seed=c.seed, hold_damping=c.hold_damping)
    return task, sim, session


@dataclasses.dataclass(frozen=True)
class StepOutputs:
    """What is due after one physics step, stamped stamp_ns (the state after it)."""

    stamp_ns: int
    terms: dict[str, float] | None = None  # the task's reward terms: the end of a control step
    cloud: bool = False  # the particles' state
    metrics: dict | None = None  # the metrics (final when episode_done)
    episode_done: bool = False
    next_seed: int | None = None  # the episode done, another starts with this seed
    finished: bool = False  # the last episode is done: stop


class SimulationSession:
    """See the module docstring. `task`: an ExcavationTask of one environment."""

    def __init__(self, task, config: SessionConfig):
        self.task, self.config = task, config
        self.loop = ControlLoop(task)
        self.clock = EpisodeClock(round(1e9 * task.dt_control))
        self.episode_info: dict = {}  # the current episode's (task.reset's dict); {} before the first
        self.finished_episodes: list[dict] = []  # each: its info and final metrics
        self.start_ns: int | None = None
        self.steps = 0
        self._cloud_stamp_ns: int | None = None  # the last cloud's stamp (one cloud per state at most)
        self._cloud_due = self._metrics_due = None

    def now_ns(self) -> int:
        return self.clock.now_ns(self.task.sim.arms[0].time)

    def auto_seed(self) -> int:
        """The next episode's seed when no reset request names one: episode e of a run with base seed
        s gets episode_seed(s, 0, e), as in the in-process environment; s < 0 draws a fresh one."""
        return -1 if self.config.seed < 0 else episode_seed(self.config.seed, 0, len(self.finished_episodes))

    def start_episode(self, seed: int, tool: str, terrain: str) -> dict:
        """Reset the task (ValueError / KeyError: a bad request, nothing changed); the episode starts
        on the first control tick after the last one's end (a reset may come mid control step), with
        a cloud at its first state (the caller sends it: no camera shows the old pile)."""
        end_ns = self.now_ns() if self.episode_info else None
        info = self.task.reset(0, seed=seed, tool=tool, terrain=terrain)
        self.clock.start(end_ns, self.task.sim.arms[0].time)
        self.loop.restart()
        self.episode_info = info
        self.start_ns = self._cloud_stamp_ns = self.now_ns()
        self._metrics_due = Every(self.config.metrics_period)
        # then every cloud period of episode time (on control ticks when the period is a multiple)
        self._cloud_due = Every(self.config.cloud_period, first=self.config.cloud_period)
        return info

    def step(self, tau: np.ndarray) -> StepOutputs:
        """The arms' half of the physics step begun by loop.begin_physics_step, and what is due."""
        control = self.loop.end_physics_step(tau[None], [0])
        self.steps += 1
        stamp_ns = self.now_ns()
        episode_t = (stamp_ns - self.start_ns) * 1e-9
        sampled, truncated = (control.sampled[0], control.truncated[0]) if control is not None else (False, False)
        cloud = self._cloud_due.due(episode_t)
        # the states the metrics read, whatever the cloud rate: the cache refreshes and the episode's end
        cloud = cloud or ((sampled or truncated) and self._cloud_stamp_ns != stamp_ns)
        if cloud:
            self._cloud_stamp_ns = stamp_ns
        out = dict(stamp_ns=stamp_ns, terms=None if control is None else control.terms[0], cloud=cloud)
        if truncated:
            metrics = self.task.metrics(0)
            self.finished_episodes.append(dict(self.episode_info, **metrics))
            finished = bool(self.config.episodes) and len(self.finished_episodes) >= self.config.episodes
            return StepOutputs(**out, metrics=metrics, episode_done=True, finished=finished,
                               next_seed=None if finished else self.auto_seed())
        if self._metrics_due.due(episode_t):
            out["metrics"] = self.task.metrics(0)
        return StepOutputs(**out)

    def hold_torque(self) -> np.ndarray:
        """The safe hold, lockstep's and the watchdog's: damping, gravity held (the robot compensates
        it, or this adds it). The damping is hold_damping, but at most half a joint's inertia per
        physics step: an explicit -d qd torque on the light wrist (M_ii about 0.01 kg m^2) with d
        = 5 Nm s/rad would overshoot every step and shake it ever faster."""
        arm = self.task.sim.arms[0]
        damping = np.minimum(self.config.hold_damping, HOLD_DAMPING_SHARE * np.diag(arm.mass_matrix) / self.task.sim.dt)
        hold = -damping * arm.qd
        return hold if self.task.sim_config.arm.robot_compensates_gravity else hold + arm.bias_torque


def episode_started(info: dict) -> str:
    return (f"episode {info['episode_id']}: seed {info['seed']}, tool {info['tool']}, terrain "
            f"{info['terrain']}, density {info['density']:.0f}, friction {info['friction']:.2f}, "
            f"cohesion {info['cohesion']:.3f}, gravity {info['gravity']:.4f}")


def episode_done(metrics: dict) -> str:
    return (f"episode {metrics['episode_id']} done: volume {metrics['excavated_volume']:.4f} L, dust "
            f"{metrics['dust']:.3f} (paper's reading {metrics['dust_paper']:.3f}), jerk "
            f"{metrics['jerk_mean_squared']:.3f}")


class StepProfile:
    """Lockstep's profile: wall s waiting for effort commands [between ticks, at control ticks] (the
    policy answers those first) and the steps of each; wall s publishing the state, in the particles'
    half (and the stepping thread's CPU s in it: less when it waited for the GIL or a core) and in the
    arms' half with its outputs."""

    def __init__(self):
        self.waited = np.zeros(2)
        self.waited_steps = np.zeros(2, dtype=int)
        self.spent = {"state": 0.0, "particles": 0.0, "arms and outputs": 0.0}
        self.particles_cpu = 0.0

    def add(self, tick: bool, began: float, published: float, stepped: float, answered: float,
            particles_cpu: float = 0.0) -> None:
        """One step's perf_counter readings: begun, state published, particles' half queued, answered;
        the thread's CPU seconds in the particles' half."""
        self.spent["state"] += published - began
        self.spent["particles"] += stepped - published
        self.particles_cpu += particles_cpu
        self.waited[int(tick)] += answered - stepped
        self.waited_steps[int(tick)] += 1

    def outputs(self, seconds: float) -> None:
        """One step's arms' half with its outputs (and a next episode's start)."""
        self.spent["arms and outputs"] += seconds

    def summary(self, steps: int) -> str:
        wait_ms = 1e3 * self.waited / np.maximum(self.waited_steps, 1)
        ms = {k: 1e3 * v / max(steps, 1) for k, v in self.spent.items()}
        return (f"a step (ms): state {ms['state']:.2f}, particles {ms['particles']:.2f} (CPU "
                f"{1e3 * self.particles_cpu / max(steps, 1):.2f}), arms and outputs {ms['arms and outputs']:.2f}"
                f"; waited for the effort command {wait_ms[1]:.2f} at control ticks, {wait_ms[0]:.2f} between")


def stopped(session: SimulationSession, commands) -> str:
    """The stop summary: steps, episodes, commands missed and rejected, holds (an EffortCommands)."""
    return (f"stopped after {session.steps} steps, {len(session.finished_episodes)} episodes, "
            f"{commands.missed} missed and {commands.rejected} rejected commands, "
            f"{commands.watchdog.held_steps} steps held ({commands.watchdog.holds} holds)")
