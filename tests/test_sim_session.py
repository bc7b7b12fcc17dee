"""The simulator node's session (regolith_sim.session) without DDS or physics: a fake task of 250 Hz
physics and 50 Hz control whose episodes last a few control steps; what is due after each step."""

from __future__ import annotations

import types

import numpy as np
import pytest

from regolith_sim.session import SessionConfig, SimulationSession, StepProfile, configs, episode_done, episode_started
from regolith_sim.task import episode_seed

DT = 0.004  # s: 250 Hz physics, 5 a control step


class FakeArm:
    steps = 0
    qd = np.array([1.0, -2.0, 0, 0, 0, 0, 0.5])
    mass_matrix = np.diag([2.0, 2.0, 1.0, 1.0, 0.1, 0.01, 0.01])
    bias_torque = np.arange(7.0)

    @property
    def time(self):  # MuJoCo's clock: s since the episode's reset
        return self.steps * DT


class FakeTask:
    """What the session touches of an ExcavationTask: an arm clock, episodes of `control_steps`
    control steps, a particle cache refreshed every `sample_every` control steps."""

    physics_per_control, dt_control = 5, 0.02

    def __init__(self, control_steps=6, sample_every=4, compensates=True):
        self.control_steps, self.sample_every = control_steps, sample_every
        self.resets, self.torques = [], []
        self.done_steps = 0
        task = self
        self.arm = arm = FakeArm()

        class Sim:
            dt = DT
            arms = [arm]

            def step_particles(self):
                pass

            def step_arms(self, torques):
                task.torques.append(np.asarray(torques).copy())
                arm.steps += 1

        self.sim = Sim()
        self.sim_config = types.SimpleNamespace(arm=types.SimpleNamespace(robot_compensates_gravity=compensates))
        self.episodes = [types.SimpleNamespace(metrics=types.SimpleNamespace(
            sample_due=lambda: task.done_steps % task.sample_every == 0))]

    def reset(self, env, seed=None, tool="", terrain=""):
        self.resets.append((seed, tool, terrain))
        self.arm.steps, self.done_steps = 0, 0  # MuJoCo's clock restarts at 0
        return {"episode_id": len(self.resets), "seed": seed, "tool": tool or "t", "terrain": terrain or "flat"}

    def before_physics_step(self):
        pass

    def after_control_steps(self, envs):
        self.done_steps += 1
        return [{"reward/lift": 0.5, "penalty/dust": -0.25}]

    def truncated(self, env):
        return self.done_steps >= self.control_steps

    def metrics(self, env):
        return {"episode_id": len(self.resets), "episode_time": self.arm.time, "excavated_volume": 1.0}


def make(task=None, **config):
    config = {"cloud_period": 0.04, "metrics_period": 0.05, "seed": 7, **config}
    task = task or FakeTask()
    return task, SimulationSession(task, SessionConfig(**config))


def run_steps(session, n, tau=np.zeros(7)):
    outs = []
    for _ in range(n):
        session.loop.begin_physics_step()
        outs.append(session.step(tau))
    return outs


def test_the_schedule_of_one_episode():
    task, session = make()
    session.start_episode(session.auto_seed(), "", "")
    assert session.start_ns == 0 and session.now_ns() == 0
    outs = run_steps(session, 30)  # 6 control steps: the whole episode
    ms = [o.stamp_ns // 1_000_000 for o in outs]
    assert ms == list(range(4, 124, 4))
    # reward terms after each control step's fifth physics step, nowhere else
    assert [m for m, o in zip(ms, outs) if o.terms is not None] == [20, 40, 60, 80, 100, 120]
    assert outs[4].terms == {"reward/lift": 0.5, "penalty/dust": -0.25}
    # clouds every 40 ms, and where a control step read the particles' cache (its 1st and 5th: 20 and
    # 100 ms) and at the end (120 ms, also a period's)
    assert [m for m, o in zip(ms, outs) if o.cloud] == [20, 40, 80, 100, 120]
    # metrics at the first step, every 50 ms of episode time after its start, the final ones at the end
    assert [m for m, o in zip(ms, outs) if o.metrics is not None] == [4, 52, 100, 120]
    assert [o.episode_done for o in outs].index(True) == 29 and not outs[25].episode_done
    last = outs[-1]
    assert last.metrics["episode_time"] == pytest.approx(0.12) and not last.finished
    assert last.next_seed == episode_seed(7, 0, 1) != episode_seed(7, 0, 0)
    assert session.finished_episodes == [{"episode_id": 1, "seed": episode_seed(7, 0, 0), "tool": "t",
                                          "terrain": "flat", "episode_time": pytest.approx(0.12),
                                          "excavated_volume": 1.0}]
    assert session.steps == 30 and len(task.torques) == 30 and task.torques[0].shape == (1, 7)


def test_a_cache_refresh_off_the_cloud_period_gets_its_own_cloud():
    task, session = make(FakeTask(control_steps=6, sample_every=3), cloud_period=1.0)
    session.start_episode(1, "", "")
    outs = run_steps(session, 30)
    # refreshes read at control steps 1 and 4 (20, 80 ms) and the end (120 ms); the period never comes
    assert [o.stamp_ns // 1_000_000 for o in outs if o.cloud] == [20, 80, 120]


def test_the_next_episode_starts_on_the_control_tick_after_the_end_with_its_seed():
    task, session = make(episodes=2)
    session.start_episode(session.auto_seed(), "spade", "seed:3")
    end = run_steps(session, 30)[-1]
    session.start_episode(end.next_seed, "spade", "seed:3")
    assert task.resets == [(episode_seed(7, 0, 0), "spade", "seed:3"), (episode_seed(7, 0, 1), "spade", "seed:3")]
    assert session.start_ns == 140_000_000  # one control period after the end (120 ms), on a tick
    assert session.loop.at_control_tick
    outs = run_steps(session, 30)
    assert outs[0].stamp_ns == 144_000_000 and outs[4].terms is not None  # ticks stay on multiples
    assert outs[-1].episode_done and outs[-1].finished and outs[-1].next_seed is None
    assert len(session.finished_episodes) == 2


def test_a_reset_mid_control_step_restarts_it_on_the_next_tick():
    task, session = make()
    session.start_episode(1, "", "")
    run_steps(session, 7)  # 28 ms: two physics steps into the second control step
    session.start_episode(2, "", "")
    assert session.start_ns == 40_000_000 and session.loop.at_control_tick
    outs = run_steps(session, 5)
    assert [o.terms is not None for o in outs] == [False] * 4 + [True]
    assert outs[0].cloud is False  # the start's cloud is the caller's; the period counts from the start


def test_seeds_a_fresh_one_per_episode_for_a_negative_base_seed():
    _, session = make(seed=-1)
    assert session.auto_seed() == -1


def test_the_hold_damps_at_most_half_a_joints_inertia_a_step_and_adds_gravity_unless_compensated():
    for compensates in (True, False):
        task, session = make(FakeTask(compensates=compensates), hold_damping=5.0)
        damping = np.minimum(5.0, 0.5 * np.diag(task.arm.mass_matrix) / DT)
        assert damping.tolist() == [5.0, 5.0, 5.0, 5.0, 5.0, 1.25, 1.25]  # the light wrist's capped
        expected = -damping * task.arm.qd + (0.0 if compensates else task.arm.bias_torque)
        np.testing.assert_allclose(session.hold_torque(), expected, rtol=0, atol=1e-12)


def test_the_profile_and_the_log_lines():
    profile = StepProfile()
    profile.add(True, 0.0, 0.001, 0.003, 0.007, 0.0015)  # a control tick: 4 ms waited
    profile.add(False, 1.0, 1.001, 1.002, 1.003, 0.0009)  # between: 1 ms
    profile.outputs(0.004)
    assert profile.summary(steps=2) == ("a step (ms): state 1.00, particles 1.50 (CPU 1.20), arms and outputs 2.00; "
                                        "waited for the effort command 4.00 at control ticks, 1.00 between")
    info = {"episode_id": 3, "seed": 9, "tool": "spade", "terrain": "flat", "density": 1500.2, "friction": 0.5,
            "cohesion": 0.01, "gravity": 1.62}
    assert episode_started(info) == ("episode 3: seed 9, tool spade, terrain flat, density 1500, friction 0.50, "
                                     "cohesion 0.010, gravity 1.6200")
    assert episode_done({"episode_id": 3, "excavated_volume": 0.5, "dust": 0.1, "dust_paper": 0.2,
                         "jerk_mean_squared": 3.0}).startswith("episode 3 done: volume 0.5000 L, dust 0.100")


def test_the_nodes_parameters_map_onto_the_task_simulation_and_session():
    from regolith_sim.nodes.parameters import SimulatorConfig
    c = SimulatorConfig(particles=500, substeps=3, iterations=2, episode_duration=4.0, terrain_pool=(5, 6),
                        flat_terrain=True, randomize_material=False, particle_term_interval=1.0, physics_rate_hz=500.0,
                        device="", robot_compensates_gravity=False, pointcloud_rate=10.0, metrics_rate=4.0,
                        episodes=3, seed=-2, hold_damping=2.5)
    task, sim, session = configs(c)
    assert (task.episode_duration, task.terrain_pool, task.flat, task.randomize_material,
            task.particle_term_interval) == (4.0, (5, 6), True, False, 1.0)
    assert (sim.num_envs, sim.physics_rate_hz, sim.device, sim.arm.robot_compensates_gravity) == (1, 500.0, None, False)
    assert (sim.granular.particles_per_env, sim.granular.substeps, sim.granular.iterations) == (500, 3, 2)
    assert session == SessionConfig(cloud_period=0.1, metrics_period=0.25, episodes=3, seed=-2, hold_damping=2.5)
