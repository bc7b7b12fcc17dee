"""One decimation and schedule loop over the excavation task, the in-process environment's
(regolith_policy.env.ExcavationEnv) and the simulator node's: no ROS here.

- ControlLoop: the physics steps (250 Hz) of each control step (50 Hz), each split in two halves
  (the particles', which needs no torques, then the arms'), and after a control step's last physics
  step the task's reward terms, whether that step read the particles, and which episodes ended.
  The caller supplies the torques: the in-process environment from its controllers, the simulator
  node from the controller's effort commands.
- EpisodeClock: sim time in ns across episodes, monotonic; each episode starts on the first control
  tick after the previous one's end (MuJoCo's clock restarts at 0 every episode).
- Every: a schedule in episode time (the node's clouds and metrics messages).

    loop = ControlLoop(task)
    loop.begin_physics_step()          # gravity re-sample, the particles' half
    tau = ...                          # torques for the state now (loop.at_control_tick: a new action)
    step = loop.end_physics_step(tau, envs)   # None, or the ControlStep just completed
"""

from __future__ import annotations

import dataclasses

import numpy as np


def physics_per_control(physics_rate_hz: float, control_rate_hz: float) -> int:
    """n_substeps = physics_rate / control_rate, which must be a whole number."""
    n = int(round(physics_rate_hz / control_rate_hz))
    if n < 1 or abs(n * control_rate_hz - physics_rate_hz) > 1e-9:
        raise ValueError(f"the physics rate ({physics_rate_hz} Hz) must be a multiple of the control rate "
                         f"({control_rate_hz} Hz)")
    return n


@dataclasses.dataclass(frozen=True)
class ControlStep:
    """What a completed control step gave, per environment of `envs` (in that order)."""

    envs: list[int]
    terms: list[dict[str, float]]  # the task's reward terms (regolith_sim.task.SIM_REWARD_TERMS)
    sampled: list[bool]  # whether it read the particles (the 2 s cache's refresh)
    truncated: list[bool]  # the episode's last control step


class ControlLoop:
    """The decimation loop of an ExcavationTask (all its environments step together)."""

    def __init__(self, task):
        self.task = task
        self.physics_per_control = task.physics_per_control
        self.phase = 0  # physics steps done of the current control step

    @property
    def at_control_tick(self) -> bool:
        """The state now starts a control step: the one where a new action is applied."""
        return self.phase == 0

    def restart(self) -> None:
        """A new episode starts a control step (the simulator node's resets may come mid-step)."""
        self.phase = 0

    def begin_physics_step(self) -> None:
        """Gravity re-sampled where due, then the particles' half of the step (on a GPU only queued:
        the caller's torques are computed, or waited for, while it runs)."""
        self.task.before_physics_step()
        self.task.sim.step_particles()

    def end_physics_step(self, torques: np.ndarray, envs) -> ControlStep | None:
        """The arms' half with torques (E, 7); after the control step's last physics step, the
        task's control step of `envs` (the environments whose episode the step belongs to)."""
        self.task.sim.step_arms(torques)
        self.phase += 1
        if self.phase < self.physics_per_control:
            return None
        self.phase = 0
        envs = [int(e) for e in envs]
        sampled = [self.task.episodes[e].metrics.sample_due() for e in envs]
        terms = self.task.after_control_steps(envs)
        return ControlStep(envs=envs, terms=terms, sampled=sampled, truncated=[self.task.truncated(e) for e in envs])


class EpisodeClock:
    """Sim time (ns) across episodes: an offset onto the episode's own clock (MuJoCo's, in s)."""

    def __init__(self, period_ns: int):
        self.period_ns = int(period_ns)
        self.offset_ns = 0
        self.start_ns: int | None = None  # of the current episode; None before the first

    def now_ns(self, sim_time: float) -> int:
        return self.offset_ns + round(sim_time * 1e9)

    def start(self, end_ns: int | None, sim_time: float) -> int:
        """A new episode whose clock reads sim_time now: it starts at 0 (the first), else on the
        first control tick after end_ns (the previous episode's last stamp), so that its control
        ticks stay on multiples of the control period, where the policy and the controller act."""
        start_ns = 0 if end_ns is None else (int(end_ns) // self.period_ns + 1) * self.period_ns
        self.offset_ns = start_ns - round(sim_time * 1e9)
        self.start_ns = start_ns
        return start_ns

    def episode_time(self, t_ns: int) -> float:
        return (t_ns - self.start_ns) * 1e-9


class Every:
    """Due every `period` s of episode time from `first` (a tick within 1 ns of a multiple counts)."""

    def __init__(self, period: float, first: float = 0.0):
        self.period = float(period)
        self.next = float(first)

    def due(self, t: float) -> bool:
        """Whether t reached the next time; if so the one after becomes next."""
        if t >= self.next - 1e-9:
            self.next += self.period
            return True
        return False
