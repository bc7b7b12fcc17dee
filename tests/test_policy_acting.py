"""The policy's acting (regolith_policy.acting) without ROS: the episode's first observation, an
action as a command, unusable readings skipped, and a non-finite action held, never published."""

from __future__ import annotations

import numpy as np
import pytest

from regolith_contract.actions import DEFAULT_SCALES, Mode, action_to_command
from regolith_contract.rotations import quaternion_matrix, rotvec_to_quaternion
from regolith_osc_controller.config import ControllerConfig
from regolith_policy.acting import Acting, Reading, hold_target
from regolith_policy.interface import NonFiniteAction

TICK = 20_000_000
TOOL = {"mouth_direction": np.array([1.0, 0.0, 0.0]), "tool_center_point": None, "tool_vertices": None}
R = quaternion_matrix(rotvec_to_quaternion(np.array([0.1, -0.2, 0.3])))


class Agent:
    action_dim = 18

    def __init__(self):
        self.seen, self.resets, self.next = [], 0, None

    def reset(self):
        self.resets += 1

    def act(self, obs):
        self.seen.append(obs)
        return np.full(18, 0.5) if self.next is None else self.next


def reading(z=0.3):
    return Reading(np.zeros(7), np.zeros(7), np.zeros(7), np.array([0.5, 0.0, z]), R)


@pytest.fixture
def acting():
    logs = []
    a = Acting(Agent(), Mode.ADAPTIVE, ControllerConfig(), lambda level, text, key=None: logs.append(level))
    a.logs = logs
    return a


def test_an_action_becomes_its_command_and_the_episode_start_is_marked(acting):
    acting.new_episode(10 * TICK)
    assert acting.agent.resets == 1
    assert acting.act(9 * TICK, reading(), None, TOOL) is not None  # a late state of the previous episode
    target = acting.act(11 * TICK, reading(), None, TOOL)
    acting.act(12 * TICK, reading(), None, TOOL)
    first = [obs.is_first for obs in acting.agent.seen]
    assert first == [False, True, False] and acting.agent.seen[1].time == pytest.approx(0.02)
    command = action_to_command(np.full(18, 0.5), ControllerConfig(), Mode.ADAPTIVE)
    assert np.array_equal(target.translation, command.translation) and list(target.action) == [0.5] * 18
    assert acting.actions == 3


def test_an_unusable_reading_is_skipped_and_keeps_the_first_mark(acting):
    acting.new_episode(TICK)
    assert acting.act(TICK, ValueError("non-finite observation"), None, TOOL) is None
    assert acting.skipped == 1 and acting.logs == ["warn"] and not acting.agent.seen
    acting.act(2 * TICK, reading(), None, TOOL)
    assert acting.agent.seen[0].is_first


def test_a_non_finite_action_holds_the_pose_of_its_first_tick(acting):
    acting.act(TICK, reading(), None, TOOL)
    acting.agent.next = np.full(18, np.nan)
    held = acting.act(2 * TICK, reading(0.3), None, TOOL)
    assert held.action is None and np.allclose(held.translation, 0.0) and acting.logs == ["error"]
    again = acting.act(3 * TICK, reading(0.2), None, TOOL)  # back up to the first held pose, logged once
    assert np.allclose(again.translation, [0.0, 0.0, 0.1]) and acting.logs == ["error"] and acting.refused == 2
    acting.agent.next = None
    assert acting.act(4 * TICK, reading(), None, TOOL).action is not None and acting.logs == ["error", "info"]


def test_the_hold_target_stays_within_the_controller_limits():
    hold = ControllerConfig()
    target = hold_target((np.array([0.5, 0.0, 0.0]), np.eye(3)), (np.array([0.5, 0.0, 1.0]), R), DEFAULT_SCALES)
    assert np.allclose(target.translation, [0.0, 0.0, -0.9 * hold.max_translation])
    assert np.allclose(quaternion_matrix(target.xyzw) @ R, np.eye(3), atol=1e-9)
    assert list(target.stiffness) == list(hold.hold_stiffness) and list(target.damping_ratio) == list(
        hold.hold_damping_ratio)


def test_a_learned_agent_raising_non_finite_is_held_too(acting):
    def diverged(obs):
        raise NonFiniteAction("action entries [0] of 18 are not finite")
    acting.agent.act = diverged
    assert acting.act(TICK, reading(), None, TOOL).action is None and acting.refused == 1
