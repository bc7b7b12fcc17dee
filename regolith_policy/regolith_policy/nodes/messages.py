"""The policy node's messages to numpy and back (message types only, no rclpy: tested without DDS)."""

from __future__ import annotations

import numpy as np

from regolith_contract.rotations import quaternion_matrix
from regolith_msgs.msg import OscCommand
from regolith_policy.acting import Reading, Target


def pose_arrays(pose) -> tuple[np.ndarray, np.ndarray]:
    """(tool point (3,), rotation (3, 3)) of a geometry_msgs/PoseStamped."""
    o, x = pose.pose.orientation, pose.pose.position
    return np.array([x.x, x.y, x.z]), quaternion_matrix((o.x, o.y, o.z, o.w))


class JointIndex:
    """q, qd and tau in the policy's joint order from a JointState (any order; a missing joint is a
    ValueError), the index worked out once per list of names."""

    def __init__(self, joint_names):
        self.joint_names = list(joint_names)
        self._index = None

    def __call__(self, state) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        names = list(state.name)
        if self._index is None or self._index[0] != names:
            self._index = (names, [names.index(n) for n in self.joint_names])
        idx = self._index[1]
        q = np.asarray(state.position, dtype=float)[idx]
        qd = np.asarray(state.velocity, dtype=float)[idx]
        tau = np.asarray(state.effort, dtype=float)[idx] if len(state.effort) == len(names) else np.zeros(7)
        return q, qd, tau


def reading(joints: JointIndex, state, pose) -> Reading:
    """A tick's joint state and ee_pose as the agent reads them; ValueError if not finite."""
    q, qd, tau = joints(state)
    tcp, R = pose_arrays(pose)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tcp)) and np.all(np.isfinite(R))):
        raise ValueError("non-finite observation")
    return Reading(q, qd, tau, tcp, R)


def tool_description(msg, mouth_before: np.ndarray) -> tuple[dict, bool]:
    """What the agent sees of a regolith_msgs/ToolGeometry: ({mouth_direction, tool_center_point,
    tool_vertices}, finite). A mouth direction that is not finite or zero keeps mouth_before; a
    non-finite centre point or mesh gives None for both (the agent ignores the tool's shape)."""
    d = np.array([msg.mouth_direction.x, msg.mouth_direction.y, msg.mouth_direction.z])
    mouth = d / np.linalg.norm(d) if np.all(np.isfinite(d)) and np.linalg.norm(d) > 1e-6 else mouth_before
    c = msg.tool_center_point
    tcp = np.array([c.x, c.y, c.z])
    vertices = np.array([[v.x, v.y, v.z] for v in msg.mesh.vertices], dtype=float).reshape(-1, 3)
    ok = bool(np.all(np.isfinite(tcp)) and np.all(np.isfinite(vertices)))
    return {"mouth_direction": mouth, "tool_center_point": tcp if ok else None,
            "tool_vertices": vertices if ok else None}, ok


def depth_image(msg) -> np.ndarray:
    """(H, W) metres of a sensor_msgs/Image 32FC1; ValueError for any other layout."""
    if msg.encoding != "32FC1" or msg.height < 1 or msg.width < 1 or \
            len(msg.data) != msg.height * msg.width * 4 or msg.step != msg.width * 4:
        raise ValueError(f"{msg.width} x {msg.height} {msg.encoding!r} image with step {msg.step} and "
                         f"{len(msg.data)} bytes (need 32FC1, step = 4 width)")
    dtype = ">f4" if msg.is_bigendian else "<f4"
    return np.frombuffer(bytes(msg.data), dtype=dtype).reshape(msg.height, msg.width)


def osc_command(stamp, frame: str, mode: int, target: Target) -> OscCommand:
    """An OscCommand; stiffness, damping ratio and action left empty where None."""
    msg = OscCommand()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.mode = int(mode)
    tr, rot = msg.displacement.translation, msg.displacement.rotation
    tr.x, tr.y, tr.z = (float(v) for v in target.translation)
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in target.xyzw)
    if target.stiffness is not None:
        msg.stiffness = [float(v) for v in target.stiffness]
    if target.damping_ratio is not None:
        msg.damping_ratio = [float(v) for v in target.damping_ratio]
    if target.action is not None:
        msg.action = [float(v) for v in target.action]
    return msg
