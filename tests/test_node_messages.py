"""The controller's and the policy's messages to numpy and back (their nodes' messages modules), without
DDS: what goes out is what the numbers say, what comes in is refused where the nodes refuse it."""

from __future__ import annotations

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point
from sensor_msgs.msg import Image, JointState

from regolith_contract import panda
from regolith_contract.actions import DEFAULT_SCALES
from regolith_contract.rotations import quaternion_matrix, rotvec_to_quaternion
from regolith_msgs.msg import OscCommand, ToolGeometry
from regolith_osc_controller.config import ControllerConfig
from regolith_osc_controller.nodes import messages as cm
from regolith_osc_controller.osc import CommandError, Status
from regolith_policy.nodes import messages as pm

STAMP = Time(sec=3, nanosec=20_000_000)
R = quaternion_matrix(rotvec_to_quaternion(np.array([0.1, -0.2, 0.3])))


# ------------------------------------------------------------------------------ controller
def test_effort_and_pose_messages_carry_the_numbers():
    out = cm.effort_message(STAMP, panda.JOINT_NAMES, np.arange(7.0), Status.TRACKING)
    assert out.header.stamp == STAMP and list(out.name) == list(panda.JOINT_NAMES)
    assert list(out.effort) == list(range(7)) and out.status == int(Status.TRACKING)
    pose = cm.pose_message(STAMP, "panda_link0", np.array([0.4, 0.1, 0.2]), R)
    assert pose.header.frame_id == "panda_link0" and pose.header.stamp == STAMP
    tcp, back = pm.pose_arrays(pose)  # the policy reads what the controller wrote
    assert tcp.tolist() == [0.4, 0.1, 0.2] and np.allclose(back, R, atol=1e-12)


def tool(mass=0.5, inertia=None, com=(0.0, 0.0, 0.05)) -> ToolGeometry:
    msg = ToolGeometry(name="t", mass=mass)
    msg.center_of_mass = Point(x=com[0], y=com[1], z=com[2])
    msg.inertia = list(np.eye(3).ravel() * 1e-3 if inertia is None else inertia)
    return msg


def test_tool_payload_and_its_refusals():
    mass, com, inertia = cm.tool_payload(tool())
    assert mass == 0.5 and com == (0.0, 0.0, 0.05) and np.array_equal(inertia, np.eye(3) * 1e-3)
    ControllerConfig().with_payload(mass, com, inertia).validate()
    for bad in (tool(mass=-1.0), tool(mass=float("nan")), tool(com=(0.0, float("inf"), 0.0)),
                tool(inertia=[np.nan] + [0.0] * 8)):
        with pytest.raises(ValueError):
            cm.tool_payload(bad)


def test_command_target_checks_what_the_core_cannot_see():
    msg = OscCommand(mode=OscCommand.MODE_ADAPTIVE)
    msg.displacement.translation.x, msg.displacement.rotation.w = 0.01, 1.0
    msg.stiffness, msg.damping_ratio = [100.0] * 6, [1.0] * 6
    target = cm.command_target(msg, "panda_link0")
    assert target["mode"] == OscCommand.MODE_ADAPTIVE
    assert target["displacement"] == ((0.01, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    assert list(target["kp"]) == [100.0] * 6 and list(target["zeta"]) == [1.0] * 6
    msg.header.frame_id = "world"
    with pytest.raises(CommandError, match="not the base frame") as info:
        cm.command_target(msg, "panda_link0")
    assert info.value.reason == "frame"
    msg.header.frame_id = ""
    msg.action = [0.0] * 5
    with pytest.raises(CommandError, match="action needs 0, 6, 12 or 18 values, got 5") as info:
        cm.command_target(msg, "panda_link0")
    assert info.value.reason == "length"


# ------------------------------------------------------------------------------ policy
def state(names=panda.JOINT_NAMES, effort=True) -> JointState:
    msg = JointState(name=list(names))
    order = [panda.JOINT_NAMES.index(n) if n in panda.JOINT_NAMES else 9 for n in names]
    msg.position = [float(k) for k in order]
    msg.velocity = [10.0 * k for k in order]
    msg.effort = [100.0 * k for k in order] if effort else []
    return msg


def test_joint_index_and_observation():
    joints = pm.JointIndex(panda.JOINT_NAMES)
    q, qd, tau = joints(state(["finger", *panda.JOINT_NAMES[::-1]]))
    assert q.tolist() == list(range(7)) and qd.tolist() == [10.0 * k for k in range(7)]
    assert tau.tolist() == [100.0 * k for k in range(7)]
    assert joints(state(effort=False))[2].tolist() == [0.0] * 7  # no effort: zeros
    with pytest.raises(ValueError):
        joints(state(panda.JOINT_NAMES[:6]))
    pose = cm.pose_message(STAMP, "panda_link0", np.array([0.4, 0.1, 0.2]), R)
    tool = {"mouth_direction": np.array([0.0, 1.0, 0.0]), "tool_center_point": None, "tool_vertices": None}
    obs = pm.observation(joints, state(), pose, 3_020_000_000, 3_000_000_000, True, tool)
    assert obs.time == pytest.approx(0.02) and obs.is_first and obs.stamp_ns == 3_020_000_000
    assert obs.tcp.tolist() == [0.4, 0.1, 0.2] and obs.mouth_direction.tolist() == [0.0, 1.0, 0.0]
    bad = state()
    bad.position = [np.nan] + list(bad.position[1:])
    with pytest.raises(ValueError, match="non-finite observation"):
        pm.observation(joints, bad, pose, 0, 0, False, tool)


def test_tool_description_keeps_a_good_mouth_and_drops_a_bad_shape():
    msg = ToolGeometry(name="t")
    msg.mouth_direction = Point(x=0.0, y=0.0, z=2.0)
    msg.tool_center_point = Point(x=0.0, y=0.0, z=0.15)
    msg.mesh.vertices = [Point(x=0.0, y=0.0, z=0.0), Point(x=0.1, y=0.0, z=0.0)]
    seen, ok = pm.tool_description(msg, np.array([1.0, 0.0, 0.0]))
    assert ok and seen["mouth_direction"].tolist() == [0.0, 0.0, 1.0]
    assert seen["tool_center_point"].tolist() == [0.0, 0.0, 0.15] and seen["tool_vertices"].shape == (2, 3)
    msg.mouth_direction = Point()  # zero: the previous one stays
    msg.tool_center_point = Point(x=np.nan)
    seen, ok = pm.tool_description(msg, np.array([1.0, 0.0, 0.0]))
    assert not ok and seen["mouth_direction"].tolist() == [1.0, 0.0, 0.0]
    assert seen["tool_center_point"] is None and seen["tool_vertices"] is None


def test_depth_image_decodes_32fc1_and_refuses_the_rest():
    depth = np.array([[0.5, 1.0, np.inf], [0.3, np.nan, 1.5]], dtype="<f4")
    msg = Image(height=2, width=3, encoding="32FC1", step=12, data=depth.tobytes())
    assert np.array_equal(pm.depth_image(msg), depth, equal_nan=True)
    big = Image(height=2, width=3, encoding="32FC1", step=12, is_bigendian=1, data=depth.astype(">f4").tobytes())
    assert np.array_equal(pm.depth_image(big), depth, equal_nan=True)
    for bad in (Image(height=2, width=3, encoding="16UC1", step=6, data=bytes(12)),
                Image(height=2, width=3, encoding="32FC1", step=12, data=bytes(20)),
                Image(height=0, width=0, encoding="32FC1")):
        with pytest.raises(ValueError, match="need 32FC1"):
            pm.depth_image(bad)


def test_osc_command_and_the_hold_target():
    msg = pm.osc_command(STAMP, "panda_link0", OscCommand.MODE_IK, [0.01, 0.0, 0.0], (0.0, 0.0, 0.0, 1.0))
    assert msg.mode == OscCommand.MODE_IK and msg.header.frame_id == "panda_link0"
    assert len(msg.action) == 0 and cm.command_target(msg, "panda_link0")["displacement"][0] == (0.01, 0.0, 0.0)
    held = (np.array([0.5, 0.0, 0.0]), np.eye(3))
    translation, xyzw, kp, zeta = pm.hold_target(held, (np.array([0.5, 0.0, 1.0]), R), DEFAULT_SCALES)
    hold = ControllerConfig()
    # back toward the held pose, within the controller's displacement limit, with its hold gains
    assert np.allclose(translation, [0.0, 0.0, -0.9 * hold.max_translation])
    assert np.allclose(quaternion_matrix(xyzw) @ R, np.eye(3), atol=1e-9)
    assert list(kp) == list(hold.hold_stiffness) and list(zeta) == list(hold.hold_damping_ratio)
    near, _, _, _ = pm.hold_target(held, (np.array([0.49, 0.0, 0.0]), np.eye(3)), DEFAULT_SCALES)
    assert np.allclose(near, [0.01, 0.0, 0.0])
