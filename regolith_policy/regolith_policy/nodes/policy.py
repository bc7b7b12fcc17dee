"""Policy node: acts at the control rate on hardware-observable topics and publishes OSC commands.

Inputs: joint_states (sensor_msgs/JointState), ee_pose (geometry_msgs/PoseStamped, from the
controller), tool/geometry (regolith_msgs/ToolGeometry, latched: the mounted tool; a new one marks a
new episode and resets the agent's state). Output: osc_command (regolith_msgs/OscCommand), stamped
with the joint state it answers, with the normalized action attached.

With `exact_ticks` (the default, for the lockstep simulator) it acts on every joint state whose stamp
is a multiple of 1/control_rate_hz (50 Hz), once the ee_pose of the same stamp has arrived, so a
lockstep run is deterministic (an ee_pose repeated for a stamp it has answered, the controller asking
again because the command did not arrive, gets the same command again, never a new action); without
it (real hardware, arbitrary stamps) it acts on the first joint state at or after each control tick
(the matching: regolith_policy.matching.StampMatcher).
Parameters (config/policy.yaml, read-only; PolicyNodeConfig in regolith_policy.nodes.parameters):
agent (scripted | random | dreamer), checkpoint, mode (ik | osc-part | adaptive), the scripted
agent's pile_center / pile_top, the DreamerV3 agent's seed and cpu_low_precision (on a CPU, int8
weights for the large layers, about twice as fast; false: float32), and the controller's action
scales and gain ranges (they map actions to commands).
Per-step latency (observation in -> command out) is logged every 10 s and at shutdown.
An action that is not finite (a diverged checkpoint) is never published: the tick is answered with a
hold of the tool's pose instead, logged once (see _hold); a checkpoint whose weights are not finite is
refused at start-up (exit code 2).

A visual agent (a checkpoint with depth0 / depth1 inputs) also needs the depth cameras' images:
camera_<name>/depth/image_raw (sensor_msgs/Image 32FC1, metres) of the cameras named in `cameras`
(depth0 = the first), encoded for the agent by regolith_contract.observation.depth_observation over
depth_range. With exact_ticks it waits for the images stamped with the tick's joint state (the depth
camera node renders every tick at rate 50, config/visual.yaml); without, it takes each camera's
newest image not newer than the state (and waits for the first ones).
"""

from __future__ import annotations

import collections
import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.node import Node
from sensor_msgs.msg import Image, JointState

from regolith_contract import panda
from regolith_contract.actions import ACTION_DIM, ACTION_SCALE_FIELDS, action_to_command, parse_mode
from regolith_contract.observation import depth_observation
from regolith_contract.rotations import matrix_quaternion, quaternion_matrix, rotvec_to_quaternion
from regolith_msgs.msg import OscCommand, ToolGeometry
from regolith_osc_controller.config import ControllerConfig
from regolith_policy.agents import AgentObservation, CheckpointError, NonFiniteAction, finite_action, make_agent
from regolith_policy.matching import StampMatcher
from regolith_policy.nodes.parameters import POLICY, PolicyNodeConfig
from regolith_ros.parameters import declare_config
from regolith_ros.qos import IMAGE_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import stamp_to_ns


class PolicyNode(Node):
    def __init__(self, agent=None, node_name: str = "policy", **node_options):
        """`agent`: act through this object instead of the one the parameters name (the ROS-backed
        environment passes its own, see regolith_policy.ros_env)."""
        super().__init__(node_name, **node_options)
        self.node_config = cfg = declare_config(self, PolicyNodeConfig, POLICY)  # read-only, each by its rule
        self.mode = parse_mode(cfg.mode)
        self.action_dim = ACTION_DIM[self.mode]
        self.period_ns = int(round(1e9 / cfg.control_rate_hz))
        self.exact_ticks = cfg.exact_ticks
        self.joint_names = list(cfg.joint_names)
        self.base_frame = cfg.base_frame
        options = {}
        if cfg.agent == "scripted":
            options = {"pile_center": tuple(cfg.pile_center), "pile_top": float(cfg.pile_top)}
        elif cfg.agent == "dreamer":
            options = {"seed": int(cfg.seed), "low_precision": bool(cfg.cpu_low_precision)}
        elif cfg.agent == "random":
            options = {"seed": int(cfg.seed)}
        # the action scales checked together (kp_min <= kp_max, ...) as the controller checks them
        self.controller_config = ControllerConfig.from_mapping({k: getattr(cfg, k) for k in ACTION_SCALE_FIELDS})
        if agent is None:
            self.agent = make_agent(cfg.agent, self.action_dim, cfg.checkpoint, **options)
            self.kind = cfg.agent
        else:
            self.agent, self.kind = agent, type(agent).__name__

        # Created first: when a new tool and the new episode's first state are both waiting (the
        # callback group runs one at a time, e.g. while an agent's act() blocks), the executor takes
        # ready subscriptions in creation order, and the state must be seen as the episode's first
        # one, with the new tool (it went out as a later one, which hung the ROS env in 1 of 4 starts).
        self.create_subscription(ToolGeometry, "tool/geometry", self._on_tool, LATCHED_QOS)
        # depth inputs the agent asks for (depth0, depth1, ...), from the cameras in that order
        self.depth_keys = [k for k in getattr(self.agent, "keys", ()) if k.startswith("depth")]
        cameras = list(cfg.cameras)
        self.depth_range = tuple(float(v) for v in cfg.depth_range)
        depth_observation(np.zeros((1, 1)), self.depth_range)  # a bad range fails here, at start-up
        if len(cameras) < len(self.depth_keys):
            raise ValueError(f"the agent needs {len(self.depth_keys)} depth images, parameter cameras names "
                             f"{len(cameras)}: {cameras}")
        for key, camera in zip(self.depth_keys, cameras):
            self.create_subscription(Image, f"camera_{camera}/depth/image_raw",
                                     lambda msg, key=key: self._on_image(key, msg), IMAGE_QOS)
        self.matcher = StampMatcher(self.period_ns, self.exact_ticks, self.depth_keys)
        self.rejected_images = 0

        self.create_subscription(JointState, "joint_states", self._on_state, STATE_QOS)
        self.create_subscription(PoseStamped, "ee_pose", self._on_pose, STATE_QOS)
        self.command_pub = self.create_publisher(OscCommand, "osc_command", STATE_QOS)

        self._mouth = np.array([1.0, 0.0, 0.0])
        self._tcp_flange: np.ndarray | None = None
        self._tool_vertices: np.ndarray | None = None
        self._episode_start_ns: int | None = None
        self._first = True
        self._index = None
        self.resent = 0
        self.latencies = collections.deque(maxlen=5000)
        self.actions = 0
        self.skipped = 0
        self.refused = 0  # non-finite actions, held instead
        self._refusing: tuple | None = None  # since when (stamp ns), the pose held, refusals before
        self.create_timer(10.0, self._report)

    # ------------------------------------------------------------------------------ inputs
    def _on_tool(self, msg: ToolGeometry) -> None:
        d = np.array([msg.mouth_direction.x, msg.mouth_direction.y, msg.mouth_direction.z])
        if np.all(np.isfinite(d)) and np.linalg.norm(d) > 1e-6:
            self._mouth = d / np.linalg.norm(d)
        c = msg.tool_center_point
        tcp = np.array([c.x, c.y, c.z])
        vertices = np.array([[v.x, v.y, v.z] for v in msg.mesh.vertices], dtype=float).reshape(-1, 3)
        ok = np.all(np.isfinite(tcp)) and np.all(np.isfinite(vertices))
        self._tcp_flange, self._tool_vertices = (tcp, vertices) if ok else (None, None)
        if not ok:
            self.get_logger().error("tool geometry with non-finite values: the agent ignores its shape")
        self._episode_start_ns = stamp_to_ns(msg.header.stamp)
        self.matcher.new_episode()
        self._refusing = None  # (a hold of the last episode's pose means nothing in this one)
        self.agent.reset()
        self._first = True
        self.get_logger().info(f"new episode (tool {msg.name!r}): agent reset")

    def _on_state(self, msg: JointState) -> None:
        t = stamp_to_ns(msg.header.stamp)
        if self.matcher.add_state(t, msg):
            self._try_act(t)

    def _on_pose(self, msg: PoseStamped) -> None:
        t = stamp_to_ns(msg.header.stamp)
        again = self.matcher.sent_for(t)
        if again is not None:  # the controller asks again: the command may have been lost
            self.command_pub.publish(again)
            self.resent += 1
            return
        if self.matcher.add_pose(t, msg):
            self._try_act(t)

    def _on_image(self, key: str, msg: Image) -> None:
        try:
            if msg.encoding != "32FC1" or msg.height < 1 or msg.width < 1 or \
                    len(msg.data) != msg.height * msg.width * 4 or msg.step != msg.width * 4:
                raise ValueError(f"{msg.width} x {msg.height} {msg.encoding!r} image with step {msg.step} and "
                                 f"{len(msg.data)} bytes (need 32FC1, step = 4 width)")
            dtype = ">f4" if msg.is_bigendian else "<f4"
            depth = np.frombuffer(bytes(msg.data), dtype=dtype).reshape(msg.height, msg.width)
        except ValueError as err:
            self.rejected_images += 1
            self.get_logger().warn(f"rejected {key} image #{self.rejected_images}: {err}", throttle_duration_sec=1.0)
            return
        t = stamp_to_ns(msg.header.stamp)
        for waiting in self.matcher.add_image(key, t, depth_observation(depth, self.depth_range)):
            self._try_act(waiting)

    # ------------------------------------------------------------------------------ acting
    def _try_act(self, t: int) -> None:
        started = time.perf_counter()
        matched = self.matcher.take(t)
        if matched is None:
            return  # waits for the rest of the tick's inputs
        state, pose, depth = matched
        try:
            obs = self._observation(t, state, pose)
            obs.depth = depth
            action = finite_action(self.agent.act(obs), self.action_dim)
            command = action_to_command(action, self.controller_config, self.mode)
        except NonFiniteAction as err:
            self._hold(t, state, pose, err)
            return
        except (ValueError, KeyError) as err:
            self.skipped += 1
            self.get_logger().warn(f"no action at t={t * 1e-9:.3f} s: {err}", throttle_duration_sec=1.0)
            return
        if self._refusing is not None:
            since, _, _, before = self._refusing
            self.get_logger().info(f"the agent acts again at t={t * 1e-9:.3f} s, after {self.refused - before} "
                                   f"non-finite actions held since t={since * 1e-9:.3f} s")
            self._refusing = None
        self.actions += 1
        self._send(t, state.header.stamp, command.translation, rotvec_to_quaternion(command.rotation),
                   command.stiffness, command.damping_ratio, action)
        self.latencies.append(time.perf_counter() - started)

    def _hold(self, t: int, state: JointState, pose: PoseStamped, err: NonFiniteAction) -> None:
        """A non-finite action is never published: the tick is answered with a hold of the tool's pose
        of the first such tick instead (the controller's hold gains; no action attached, so the bag
        and the simulator's action-rate term see that no policy made it), logged once, until the agent
        gives a finite action again. A command, not silence: in lockstep the controller would wait
        command_wait_timeout for every tick."""
        o, x = pose.pose.orientation, pose.pose.position
        tcp, R = np.array([x.x, x.y, x.z]), quaternion_matrix((o.x, o.y, o.z, o.w))
        if self._refusing is None:
            self._refusing = (t, tcp, R, self.refused)
            self.get_logger().error(f"refusing the agent's action at t={t * 1e-9:.3f} s: {err}; not published, "
                                    f"holding the tool's pose of t={t * 1e-9:.3f} s until it acts finitely again")
        self.refused += 1
        _, tcp0, R0, _ = self._refusing
        cfg, hold = self.controller_config, ControllerConfig()
        back = tcp0 - tcp
        back *= min(1.0, 0.9 * hold.max_translation / max(float(np.linalg.norm(back)), 1e-12))
        self._send(t, state.header.stamp, back, matrix_quaternion(R0 @ R.T),
                   np.clip(hold.hold_stiffness, cfg.kp_min, cfg.kp_max),
                   np.clip(hold.hold_damping_ratio, cfg.zeta_min, cfg.zeta_max))

    def _send(self, t: int, stamp, translation, xyzw, stiffness=None, damping_ratio=None, action=None) -> None:
        """Publish the command answering the tick at t (and keep it for a repeated ee_pose)."""
        msg = OscCommand()
        msg.header.stamp = stamp
        msg.header.frame_id = self.base_frame
        msg.mode = int(self.mode)
        tr, rot = msg.displacement.translation, msg.displacement.rotation
        tr.x, tr.y, tr.z = (float(v) for v in translation)
        rot.x, rot.y, rot.z, rot.w = (float(v) for v in xyzw)
        if stiffness is not None:
            msg.stiffness = [float(v) for v in stiffness]
        if damping_ratio is not None:
            msg.damping_ratio = [float(v) for v in damping_ratio]
        if action is not None:
            msg.action = [float(v) for v in action]
        self.command_pub.publish(msg)
        self.matcher.sent(t, msg)

    def _observation(self, t: int, state: JointState, pose: PoseStamped) -> AgentObservation:
        names = list(state.name)
        if self._index is None or self._index[0] != names:
            self._index = (names, [names.index(n) for n in self.joint_names])
        idx = self._index[1]
        q = np.asarray(state.position, dtype=float)[idx]
        qd = np.asarray(state.velocity, dtype=float)[idx]
        tau = np.asarray(state.effort, dtype=float)[idx] if len(state.effort) == len(names) else np.zeros(7)
        o = pose.pose.orientation
        R = quaternion_matrix((o.x, o.y, o.z, o.w))
        tcp = np.array([pose.pose.position.x, pose.pose.position.y, pose.pose.position.z])
        if not (np.all(np.isfinite(q)) and np.all(np.isfinite(tcp)) and np.all(np.isfinite(R))):
            raise ValueError("non-finite observation")
        start = self._episode_start_ns if self._episode_start_ns is not None else t
        first = self._first and t >= start  # a late state of the previous episode does not start this one
        obs = AgentObservation(time=(t - start) * 1e-9, q=q, qd=qd, tau=tau, tcp=tcp, rotation=R,
                               mouth_direction=self._mouth, is_first=first,
                               tool_center_point=self._tcp_flange, tool_vertices=self._tool_vertices,
                               stamp_ns=t)
        self._first = self._first and not first
        return obs

    def _report(self, final: bool = False) -> None:
        """Counts and latency: every 10 s while acting, and always at shutdown (final)."""
        if not (self.latencies or final):
            return
        images = f", {self.rejected_images} depth images rejected" if self.depth_keys else ""
        text = f"{self.actions} actions ({self.skipped} skipped, {self.resent} resent, {self.refused} non-finite " \
               f"held{images})"
        if self.latencies:
            lat = np.array(self.latencies) * 1e3
            text += f"; latency median {np.median(lat):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms"
        if rclpy.ok():
            self.get_logger().info(text)
        else:  # after SIGINT the context is gone: rosout no longer works
            print(f"[policy] {text}", flush=True)


def _ready(node: PolicyNode) -> None:
    int8 = getattr(getattr(node.agent, "policy", None), "int8_weights", 0)
    node.get_logger().info(f"policy ready: agent {node.kind}, mode {node.mode.label} ({node.action_dim}-D)"
                           + (f", {int8 / 1e6:.1f}M int8 weights (cpu_low_precision)" if int8 else ""))


def main(args=None) -> int:
    return run_node(PolicyNode, args, name="policy", errors=(CheckpointError, ValueError), failure="cannot start",
                    on_ready=_ready, on_stop=lambda node, _: node._report(final=True))


if __name__ == "__main__":
    sys.exit(main())
