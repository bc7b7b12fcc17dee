"""What the controller node keeps of joint states (regolith_osc_controller.state), without ROS."""

from __future__ import annotations

import numpy as np
import pytest

from regolith_osc_controller.config import ControllerConfig
from regolith_osc_controller.osc import StateError
from regolith_osc_controller.state import JointOrder, PoseHistory

NAMES = tuple(f"panda_joint{i}" for i in range(1, 8))


def test_joint_order_takes_any_order_and_extra_joints():
    order = JointOrder(NAMES)
    names = ("finger",) + NAMES[::-1]
    position, velocity = [9.0] + list(range(7))[::-1], [8.0] + [10.0 * k for k in range(7)][::-1]
    q, qd = order.vectors(names, position, velocity)
    assert q.tolist() == list(range(7)) and qd.tolist() == [10.0 * k for k in range(7)]
    q2, _ = order.vectors(NAMES, range(7), range(7))  # another list of names: a new index
    assert q2.tolist() == list(range(7))


@pytest.mark.parametrize("names, position, velocity, message", [
    (NAMES, [0.0] * 6, [0.0] * 7, "7 names, 6 positions"),
    (NAMES[:6] + NAMES[:1], [0.0] * 7, [0.0] * 7, "duplicate"),
    (NAMES[:6], [0.0] * 6, [0.0] * 6, "lacks joints ['panda_joint7']"),
    (NAMES, [0.0] * 6 + [np.nan], [0.0] * 7, "non-finite"),
])
def test_joint_order_refuses_unusable_states(names, position, velocity, message):
    with pytest.raises(StateError, match=message.replace("[", r"\[").replace("]", r"\]")):
        JointOrder(NAMES).vectors(names, position, velocity)


def test_pose_history_keeps_the_latest_poses_by_stamp():
    assert PoseHistory.for_config(ControllerConfig()).length == 151  # (0.5 + 0.1) s at 250 Hz, plus one
    history = PoseHistory(3)
    for t in range(5):
        history.put(t, np.full(3, t), np.eye(3))
    assert [t in history for t in range(5)] == [False, False, True, True, True]
    history.put(3, np.zeros(3), np.eye(3))  # again: replaced, nothing else dropped
    assert history.get(3)[0].tolist() == [0.0] * 3 and 2 in history
    assert history.get(0) is None and history.get(0, "x") == "x"
    history.clear()
    assert 4 not in history
