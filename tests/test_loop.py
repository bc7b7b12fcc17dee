"""The decimation and schedule loop (regolith_sim.loop) without DDS or physics: a recording task."""

from __future__ import annotations

import types

import numpy as np
import pytest

from regolith_sim.loop import ControlLoop, EpisodeClock, Every, physics_per_control


class RecordingTask:
    """What ControlLoop touches of an ExcavationTask, recording the calls in order."""

    def __init__(self, physics_per_control=5, duration_steps=3, sample_every=2):
        self.physics_per_control = physics_per_control
        self.calls: list = []
        self.control_steps = 0
        self.duration_steps, self.sample_every = duration_steps, sample_every
        task = self

        class Sim:
            def step_particles(self):
                task.calls.append("particles")

            def step_arms(self, torques):
                task.calls.append(("arms", np.asarray(torques).tolist()))

        class Metrics:
            def sample_due(self):
                return task.control_steps % task.sample_every == 0

        self.sim = Sim()
        self.episodes = [types.SimpleNamespace(metrics=Metrics()) for _ in range(2)]

    def before_physics_step(self):
        self.calls.append("gravity")

    def after_control_steps(self, envs):
        self.calls.append(("control", list(envs)))
        self.control_steps += 1
        return [{"env": float(e)} for e in envs]

    def truncated(self, env):
        return self.control_steps >= self.duration_steps


def test_physics_per_control_is_a_whole_number_of_physics_steps():
    assert physics_per_control(250.0, 50.0) == 5
    assert physics_per_control(500.0, 50.0) == 10
    for physics, control in ((260.0, 50.0), (25.0, 50.0)):
        with pytest.raises(ValueError, match="multiple of the control rate"):
            physics_per_control(physics, control)


def test_a_control_step_is_its_physics_steps_then_the_tasks_control_step():
    task = RecordingTask()
    loop = ControlLoop(task)
    results, ticks = [], []
    for k in range(10):
        ticks.append(loop.at_control_tick)
        loop.begin_physics_step()
        results.append(loop.end_physics_step(np.full((2, 7), k), [1]))
    assert ticks == [True, False, False, False, False] * 2
    assert [r is None for r in results] == [True] * 4 + [False] + [True] * 4 + [False]
    # each physics step: gravity, then the particles' half, then the arms' with the caller's torques
    assert task.calls[:3] == ["gravity", "particles", ("arms", np.full((2, 7), 0).tolist())]
    assert task.calls[15] == ("control", [1])  # after the fifth arm step, not before
    first, second = results[4], results[9]
    assert first.envs == [1] and first.terms == [{"env": 1.0}]
    assert first.sampled == [True] and second.sampled == [False]  # read before the control step counts
    assert first.truncated == [False] and second.truncated == [False]


def test_the_episode_ends_at_a_control_steps_end_and_restart_starts_a_control_step():
    task = RecordingTask(duration_steps=1)
    loop = ControlLoop(task)
    for _ in range(3):  # a reset mid control step (the simulator node's reset service)
        loop.begin_physics_step()
        assert loop.end_physics_step(np.zeros((1, 7)), [0]) is None
    loop.restart()
    assert loop.at_control_tick
    for _ in range(4):
        loop.begin_physics_step()
        assert loop.end_physics_step(np.zeros((1, 7)), [0]) is None
    loop.begin_physics_step()
    done = loop.end_physics_step(np.zeros((1, 7)), [0])
    assert done.truncated == [True] and loop.at_control_tick


def test_episodes_start_on_the_first_control_tick_after_the_last_ones_end():
    period = 20_000_000
    clock = EpisodeClock(period)
    assert clock.start(None, 0.0) == 0 and clock.now_ns(0.004) == 4_000_000
    end = clock.now_ns(15.0)
    assert end == 15_000_000_000
    # the next episode's own clock restarts at 0: its first state is one tick after the end
    assert clock.start(end, 0.0) == end + period and clock.now_ns(0.0) == end + period
    assert clock.episode_time(clock.now_ns(0.5)) == pytest.approx(0.5)
    # a reset mid control step (12 ms after a tick) goes to the next tick; time never goes back
    mid = clock.now_ns(0.012)
    start = clock.start(mid, 0.0)
    assert start % period == 0 and mid < start <= mid + period
    assert clock.now_ns(0.004) == start + 4_000_000


def test_every_is_due_at_each_period_of_episode_time_within_a_nanosecond():
    cloud = Every(0.1, first=0.1)
    due = [round(k * 0.004, 3) for k in range(1, 101) if cloud.due(k * 0.004)]
    assert due == [0.1, 0.2, 0.3, 0.4]
    metrics = Every(1.0)
    assert metrics.due(0.004) and not metrics.due(0.996) and metrics.due(1.0 - 5e-10)
