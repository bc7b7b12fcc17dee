"""The policy's acting (regolith_policy.acting) without ROS: an episode's first observation (the
agent reset there), announced or, where none is, a new tool's, an action as a command, unusable
readings skipped, and a non-finite action held, never published."""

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
    acting.act(8 * TICK, reading(), None, TOOL)  # the node's first tick: the fresh agent's first observation
    acting.new_episode(10 * TICK)
    assert acting.agent.resets == 0  # not before the episode's first state
    assert acting.act(9 * TICK, reading(), None, TOOL) is not None  # a late state of the previous episode
    assert acting.agent.resets == 0
    target = acting.act(11 * TICK, reading(), None, TOOL)  # (its first state lost: the first at or after it)
    acting.act(12 * TICK, reading(), None, TOOL)
    assert acting.agent.resets == 1 and acting.episode_start_ns == 10 * TICK
    first = [obs.is_first for obs in acting.agent.seen]
    assert first == [True, False, True, False] and acting.agent.seen[2].time == pytest.approx(0.02)
    assert acting.agent.seen[1].time == 0.0  # (no episode had begun: times from each tick, as ever)
    command = action_to_command(np.full(18, 0.5), ControllerConfig(), Mode.ADAPTIVE)
    assert np.array_equal(target.translation, command.translation) and list(target.action) == [0.5] * 18
    assert acting.actions == 4


def test_an_episode_begins_at_the_state_stamped_with_its_start(acting):
    acting.new_episode(10 * TICK)
    acting.act(10 * TICK, reading(), None, TOOL)
    acting.new_episode(20 * TICK)
    acting.act(19 * TICK, reading(), None, TOOL)  # late: still the first episode's, its time from 10 ticks
    acting.act(20 * TICK, reading(), None, TOOL)
    seen = acting.agent.seen
    assert [obs.is_first for obs in seen] == [True, False, True] and acting.agent.resets == 2
    assert [obs.time for obs in seen] == pytest.approx([0.0, 0.18, 0.0])


def test_once_an_episode_is_announced_a_tool_starts_none(acting):
    assert acting.new_episode(TICK, announced=False)  # a tool, while none is announced (hardware)
    assert acting.new_episode(TICK)  # its episode announced: the same start
    acting.act(TICK, reading(), None, TOOL)
    assert acting.agent.resets == 1
    assert not acting.new_episode(3 * TICK, announced=False)  # the next tool: only its shape counts
    acting.act(3 * TICK, reading(), None, TOOL)
    assert acting.agent.resets == 1 and not acting.agent.seen[-1].is_first and acting.episode_start_ns == TICK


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


def test_a_new_episode_ends_a_hold_of_the_previous_ones_pose(acting):
    acting.agent.next = np.full(18, np.nan)
    acting.act(TICK, reading(0.3), None, TOOL)
    acting.new_episode(2 * TICK)
    held = acting.act(2 * TICK, reading(0.2), None, TOOL)  # still not finite: held where this episode began
    assert held.action is None and np.allclose(held.translation, 0.0) and acting.logs == ["error", "error"]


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
