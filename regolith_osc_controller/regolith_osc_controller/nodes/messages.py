"""The controller node's messages to numpy and back (message types only, no rclpy: tested without DDS)."""

from __future__ import annotations

import numpy as np
from geometry_msgs.msg import PoseStamped

from regolith_contract.rotations import matrix_quaternion
from regolith_msgs.msg import JointEffortCommand, OscCommand, ToolGeometry
from regolith_osc_controller.osc import CommandError, Status

ACTION_LENGTHS = (0, 6, 12, 18)  # none, or ik / osc-part / adaptive's action attached


def effort_message(stamp, joint_names, tau: np.ndarray, status: Status) -> JointEffortCommand:
    msg = JointEffortCommand()
    msg.header.stamp = stamp
    msg.name = list(joint_names)
    msg.effort = [float(x) for x in tau]
    msg.status = int(status)
    return msg


def pose_message(stamp, frame: str, p: np.ndarray, R: np.ndarray) -> PoseStamped:
    x, y, z, w = matrix_quaternion(R)
    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
    msg.pose.orientation.x, msg.pose.orientation.y = float(x), float(y)
    msg.pose.orientation.z, msg.pose.orientation.w = float(z), float(w)
    return msg


def tool_payload(msg: ToolGeometry) -> tuple[float, tuple, np.ndarray]:
    """(mass, center of mass, 3x3 inertia) of a mounted tool; ValueError if not usable."""
    inertia = np.asarray(msg.inertia, dtype=float)
    com = (msg.center_of_mass.x, msg.center_of_mass.y, msg.center_of_mass.z)
    if inertia.shape != (9,) or not np.all(np.isfinite(inertia)) or not np.all(np.isfinite([msg.mass, *com])) \
            or msg.mass < 0:
        raise ValueError(f"mass {msg.mass}, inertia {inertia.tolist()}")
    return msg.mass, com, inertia.reshape(3, 3)


def command_target(msg: OscCommand, base_frame: str) -> dict:
    """Controller.set_command's arguments but stamp and reference; CommandError (not yet counted: pass
    it to Controller.reject) for what the core cannot see: rosidl's setters do not check fixed array
    lengths, and the frame."""
    if len(msg.stiffness) != 6 or len(msg.damping_ratio) != 6:
        raise CommandError("length", f"stiffness and damping_ratio need 6 values, got {len(msg.stiffness)} "
                                     f"and {len(msg.damping_ratio)}")
    if len(msg.action) not in ACTION_LENGTHS:
        raise CommandError("length", f"action needs 0, 6, 12 or 18 values, got {len(msg.action)}")
    if msg.header.frame_id not in ("", base_frame):
        raise CommandError("frame", f"frame_id {msg.header.frame_id!r} is not the base frame {base_frame!r}")
    tr, rot = msg.displacement.translation, msg.displacement.rotation
    return {"mode": msg.mode, "displacement": ((tr.x, tr.y, tr.z), (rot.x, rot.y, rot.z, rot.w)),
            "kp": msg.stiffness, "zeta": msg.damping_ratio}
