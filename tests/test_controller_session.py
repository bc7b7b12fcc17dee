"""The controller node's logic (regolith_osc_controller.session) without ROS: every joint state is
answered once, in order; in lockstep a control tick's state waits for its command (early, duplicate,
stale commands, timeouts); an announced episode starts a new one, and so does a mounted tool where
none is announced."""

from __future__ import annotations

import numpy as np
import pytest

from regolith_contract import panda
from regolith_osc_controller.config import ControllerConfig
from regolith_osc_controller.nodes.parameters import ControllerNodeConfig
from regolith_osc_controller.osc import CommandError, Status
from regolith_osc_controller.session import CommandIn, ControllerSession, StateIn

TICK = 20_000_000  # 50 Hz commands
STEP = 4_000_000  # 250 Hz states


class Wire:
    """What the session sends, in order, and a wall clock the test moves."""

    def __init__(self, lockstep=True, **node):
        self.sent, self.logs, self.now = [], [], 100.0
        self.session = ControllerSession(ControllerConfig(), ControllerNodeConfig(command_lockstep=lockstep, **node),
                                         effort=lambda stamp, tau, status: self.sent.append(("effort", stamp, status)),
                                         pose=lambda stamp, p, R: self.sent.append(("pose", stamp)),
                                         log=lambda level, text, key=None: self.logs.append((level, text)),
                                         clock=lambda: self.now)

    def state(self, t_ns, q=panda.Q_DEFAULT):
        self.session.joint_state(StateIn(t_ns, t_ns, panda.JOINT_NAMES, list(q), [0.0] * 7))

    def command(self, t_ns, error=None):
        target = {"mode": 2, "displacement": ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), "kp": [100.0] * 6,
                  "zeta": [1.0] * 6}
        self.session.command(CommandIn(t_ns, None if error else target, error))

    def take(self):
        out, self.sent = self.sent, []
        return out


def test_without_lockstep_every_state_is_answered_at_once():
    w = Wire(lockstep=False)
    w.state(TICK)
    assert w.take() == [("pose", TICK), ("effort", TICK, Status.HOLD_NO_COMMAND)]
    w.command(TICK)
    w.state(TICK + STEP)
    assert w.take() == [("pose", TICK + STEP), ("effort", TICK + STEP, Status.TRACKING)]
    assert w.session.accepted_commands == 1


def test_lockstep_holds_a_tick_for_its_command_and_queues_the_states_behind_it():
    w = Wire()
    w.state(TICK)
    assert w.take() == [("pose", TICK)]  # the policy needs the pose to act; no torque yet
    w.state(TICK + STEP)  # queued behind the held one
    assert w.take() == []
    w.command(TICK)
    assert w.take() == [("effort", TICK, Status.TRACKING), ("pose", TICK + STEP),
                        ("effort", TICK + STEP, Status.TRACKING)]
    w.command(TICK)  # a repeat (the answer to a resent pose): ignored
    assert w.session.gate.duplicates == 1 and w.session.accepted_commands == 1


def test_a_command_before_its_state_is_kept_for_it():
    w = Wire()
    w.state(TICK)
    w.command(TICK)
    w.state(TICK + STEP)
    w.take()
    w.command(2 * TICK)  # early: its state has not come
    assert w.take() == [] and w.session.accepted_commands == 1
    for t in range(TICK + 2 * STEP, 2 * TICK, STEP):
        w.state(t)
    w.take()
    w.state(2 * TICK)  # held, and answered at once with the early command
    assert w.take() == [("pose", 2 * TICK), ("effort", 2 * TICK, Status.TRACKING)]
    assert w.session.accepted_commands == 2


def test_a_held_state_resends_its_pose_then_times_out():
    w = Wire(command_wait_timeout=2.0, command_resend_period=1.0)
    w.state(TICK)
    w.take()
    w.now += 1.5
    w.session.timer()
    assert w.take() == [("pose", TICK)] and w.session.gate.resent == 1
    w.now += 1.0
    w.session.timer()
    assert w.take() == [("effort", TICK, Status.HOLD_NO_COMMAND)] and w.session.gate.missed == 1
    assert [level for level, _ in w.logs] == ["info", "warn"]


def test_a_rejected_command_still_answers_its_state():
    w = Wire()
    w.state(TICK)
    w.take()
    w.command(TICK, error=CommandError("frame", "frame_id 'world' is not the base frame"))
    assert w.take() == [("effort", TICK, Status.HOLD_INVALID)]
    assert w.session.rejected_commands == 1 and w.session.controller.rejections["frame"] == 1
    for t in range(TICK + STEP, 2 * TICK + 1, STEP):
        w.state(t)
    w.take()
    w.command(2 * TICK, error=RuntimeError("garbage"))  # anything else: internal
    assert w.session.controller.rejections["internal"] == 1 and w.take() == [("effort", 2 * TICK, Status.HOLD_INVALID)]


def test_unusable_states_get_a_safe_torque():
    w = Wire(lockstep=False)
    w.state(TICK, q=[np.nan] * 7)
    assert w.take() == [("effort", TICK, Status.HOLD_NO_COMMAND)] and w.session.bad_states == 1


SCOOP = (0.3, (0.0, 0.0, 0.05), np.eye(3) * 1e-3)


def test_an_episode_answers_the_previous_one_with_the_old_controller():
    w = Wire()
    w.state(5 * TICK)  # the previous episode's last tick, still waiting
    w.state(5 * TICK + STEP)
    w.take()
    old = w.session.controller
    w.session.new_episode(6 * TICK, "episode 2")
    assert w.session.controller is not old and w.session.gate.episode_stamp_ns == 6 * TICK
    assert w.take() == [("effort", 5 * TICK, Status.HOLD_TIMEOUT), ("effort", 5 * TICK + STEP, Status.HOLD_TIMEOUT)]
    w.command(5 * TICK)  # its late answer: stale, dropped
    assert w.session.gate.stale == 1 and w.take() == []
    fresh = w.session.controller
    w.session.mount_tool("scoop", 6 * TICK, SCOOP)  # the episode's tool, before its first state
    assert w.session.controller is not fresh and w.session.controller.config.payload_mass == 0.3
    assert w.session.gate.episode_stamp_ns == 6 * TICK
    w.state(6 * TICK)
    w.command(6 * TICK)
    assert w.take() == [("pose", 6 * TICK), ("effort", 6 * TICK, Status.TRACKING)]


def test_once_episodes_are_announced_a_tool_starts_none():
    w = Wire()
    w.session.new_episode(TICK)
    w.state(TICK)
    w.command(TICK)
    w.state(TICK + STEP)
    w.take()
    acting = w.session.controller
    w.session.mount_tool("scoop", TICK + 2 * STEP, SCOOP)  # mid-episode: from the next episode on
    assert w.session.controller is acting and acting.config.payload_mass == 0.0
    assert w.session.gate.episode_stamp_ns == TICK and w.session.config.payload_mass == 0.3
    w.state(TICK + 2 * STEP)
    assert w.take() == [("pose", TICK + 2 * STEP), ("effort", TICK + 2 * STEP, Status.TRACKING)]
    w.session.new_episode(2 * TICK)
    assert w.session.controller.config.payload_mass == 0.3


def test_a_tool_before_the_first_announced_episode_starts_it_once():
    w = Wire()
    w.session.mount_tool("scoop", TICK, SCOOP)  # its tool read first: a new episode, as without /episode
    started = w.session.controller
    w.session.new_episode(TICK)  # the same episode, announced
    assert w.session.controller is started and w.session.announced
    w.session.new_episode(TICK)  # announced again: a restarted simulator reusing the stamp
    assert w.session.controller is not started


def test_without_an_announced_episode_a_mounted_tool_starts_one():
    w = Wire()
    w.state(5 * TICK)  # the previous episode's last tick, still waiting
    w.state(5 * TICK + STEP)
    w.take()
    old = w.session.controller
    w.session.mount_tool("scoop", 6 * TICK, SCOOP)
    assert w.session.controller is not old and w.session.config.payload_mass == 0.3
    assert w.take() == [("effort", 5 * TICK, Status.HOLD_TIMEOUT), ("effort", 5 * TICK + STEP, Status.HOLD_TIMEOUT)]
    w.command(5 * TICK)  # its late answer: stale, dropped
    assert w.session.gate.stale == 1 and w.take() == []
    w.session.mount_tool("broken", 7 * TICK, ValueError("mass -1"))
    assert w.session.config.payload_mass == 0.3 and w.logs[-1][0] == "error"


@pytest.mark.parametrize("announced", [False, True])
def test_time_going_back_resets_the_controller(announced):
    w = Wire(lockstep=False)
    if announced:  # still a guard once episodes are announced: a restart or replay may announce none
        w.session.new_episode(10 * TICK)
    w.state(10 * TICK)
    w.command(10 * TICK)
    w.state(TICK)
    assert w.session.resets == 1 and w.take()[-1] == ("effort", TICK, Status.HOLD_NO_COMMAND)


@pytest.mark.parametrize("lockstep", [False, True])
def test_every_state_is_answered_once_in_order(lockstep):
    w = Wire(lockstep=lockstep)
    stamps = list(range(TICK, 4 * TICK, STEP))
    for t in stamps:
        w.state(t)
        if t % TICK == 0:
            w.command(t)
    assert [s for kind, s, *_ in w.take() if kind == "effort"] == stamps
