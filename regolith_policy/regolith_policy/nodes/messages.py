"""The policy node's messages to numpy and back (message types only, no rclpy: tested without DDS)."""

from __future__ import annotations

import numpy as np

from regolith_contract.actions import ActionScales
from regolith_contract.rotations import matrix_quaternion, quaternion_matrix
from regolith_msgs.msg import OscCommand
from regolith_osc_controller.config import ControllerConfig
from regolith_policy.interface import AgentObservation

HOLD = ControllerConfig()  # the controller's hold gains and displacement limit, for a held tick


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


def observation(joints: JointIndex, state, pose, t_ns: int, start_ns: int, is_first: bool, tool: dict
                ) -> AgentObservation:
    """The agent's observation of a tick's joint state and ee_pose (tool: tool_description's);
    ValueError if it is not finite."""
    q, qd, tau = joints(state)
    tcp, R = pose_arrays(pose)
    if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tcp)) and np.all(np.isfinite(R))):
        raise ValueError("non-finite observation")
    return AgentObservation(time=(t_ns - start_ns) * 1e-9, q=q, qd=qd, tau=tau, tcp=tcp, rotation=R,
                            mouth_direction=tool["mouth_direction"], is_first=is_first,
                            tool_center_point=tool["tool_center_point"], tool_vertices=tool["tool_vertices"],
                            stamp_ns=t_ns)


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


def osc_command(stamp, frame: str, mode: int, translation, xyzw, stiffness=None, damping_ratio=None,
                action=None) -> OscCommand:
    """An OscCommand; stiffness, damping ratio and action left empty where None."""
    msg = OscCommand()
    msg.header.stamp = stamp
    msg.header.frame_id = frame
    msg.mode = int(mode)
    tr, rot = msg.displacement.translation, msg.displacement.rotation
    tr.x, tr.y, tr.z = (float(v) for v in translation)
    rot.x, rot.y, rot.z, rot.w = (float(v) for v in xyzw)
    if stiffness is not None:
        msg.stiffness = [float(v) for v in stiffness]
    if damping_ratio is not None:
        msg.damping_ratio = [float(v) for v in damping_ratio]
    if action is not None:
        msg.action = [float(v) for v in action]
    return msg


def hold_target(held: tuple[np.ndarray, np.ndarray], now: tuple[np.ndarray, np.ndarray], scales: ActionScales
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(translation, xyzw, stiffness, damping ratio) of a command back to the held pose (tcp, R) from the
    pose now: the controller's hold gains within the scales' ranges, the displacement within 0.9 of
    the controller's max_translation."""
    (tcp0, R0), (tcp, R) = held, now
    back = tcp0 - tcp
    back *= min(1.0, 0.9 * HOLD.max_translation / max(float(np.linalg.norm(back)), 1e-12))
    return (back, matrix_quaternion(R0 @ R.T), np.clip(HOLD.hold_stiffness, scales.kp_min, scales.kp_max),
            np.clip(HOLD.hold_damping_ratio, scales.zeta_min, scales.zeta_max))
