"""Policy node: at each control tick (control_rate_hz) the agent's action on joint_states, the
controller's ee_pose and the mounted tool (tool/geometry, latched), and, for a visual agent, the
depth images of `cameras`; out goes one osc_command stamped with the joint state it answers, the
normalized action attached.

Which messages make a tick's observation is StampMatcher's (regolith_policy.matching: exact_ticks for
the lockstep simulator, the first state at or after a tick on hardware); a repeated ee_pose gets the
command already sent. The agent acts through regolith_policy.acting.Acting (an episode, announced on
/episode or, where none is, by a new tool, begins at the state stamped with its start: the agent
reset, the observation is_first; a non-finite action never published, the tick holding the tool's
pose instead). The protocol is docs/interfaces.md's, the messages regolith_policy.nodes.messages',
the parameters config/policy.yaml's (PolicyNodeConfig). Latency is logged every 10 s and at shutdown.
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

from regolith_contract.actions import ACTION_DIM, ACTION_SCALE_FIELDS, parse_mode
from regolith_contract.observation import depth_observation
from regolith_msgs.msg import Episode, OscCommand, ToolGeometry
from regolith_osc_controller.config import ControllerConfig
from regolith_policy.acting import Acting
from regolith_policy.agents import make_agent
from regolith_policy.interface import CheckpointError
from regolith_policy.matching import StampMatcher
from regolith_policy.nodes.messages import JointIndex, depth_image, osc_command, reading, tool_description
from regolith_policy.nodes.parameters import POLICY, PolicyNodeConfig
from regolith_ros.episodes import EpisodeAnnouncements, sim_now_ns
from regolith_ros.logs import NodeLog
from regolith_ros.parameters import declare_config
from regolith_ros.qos import IMAGE_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import stamp_to_ns

AGENT_OPTIONS = {"scripted": lambda c: {"pile_center": tuple(c.pile_center), "pile_top": float(c.pile_top)},
                 "dreamer": lambda c: {"seed": int(c.seed), "low_precision": bool(c.cpu_low_precision)},
                 "random": lambda c: {"seed": int(c.seed)}}


class PolicyNode(Node):
    def __init__(self, agent=None, node_name: str = "policy", **node_options):
        """`agent`: act through this one instead of the parameters' (regolith_policy.nodes.ros_env's)."""
        super().__init__(node_name, **node_options)
        self.node_config = cfg = declare_config(self, PolicyNodeConfig, POLICY)  # read-only, checked
        self.mode = parse_mode(cfg.mode)
        self.action_dim = ACTION_DIM[self.mode]
        self.period_ns = int(round(1e9 / cfg.control_rate_hz))
        self.base_frame = cfg.base_frame
        # the action scales checked together (kp_min <= kp_max, ...) as the controller checks them
        self.controller_config = ControllerConfig.from_mapping({k: getattr(cfg, k) for k in ACTION_SCALE_FIELDS})
        if agent is None:
            self.agent = make_agent(cfg.agent, self.action_dim, cfg.checkpoint, **AGENT_OPTIONS[cfg.agent](cfg))
            self.kind = cfg.agent
        else:
            self.agent, self.kind = agent, type(agent).__name__
        # first: a new episode, its tool and its first state all waiting are taken in creation order,
        # and the state must see both (a later subscription hung the ROS env in 1 of 4 starts)
        self.episodes = EpisodeAnnouncements()  # which /episode messages are taken (garbage is not)
        self.create_subscription(Episode, "episode", self._on_episode, LATCHED_QOS)
        self.create_subscription(ToolGeometry, "tool/geometry", self._on_tool, LATCHED_QOS)
        self.depth_keys = [k for k in getattr(self.agent, "keys", ()) if k.startswith("depth")]  # depth0, ...
        self.depth_range = tuple(float(v) for v in cfg.depth_range)
        depth_observation(np.zeros((1, 1)), self.depth_range)  # a bad range fails here, at start-up
        if len(cfg.cameras) < len(self.depth_keys):
            raise ValueError(f"the agent needs {len(self.depth_keys)} depth images, parameter cameras names "
                             f"{len(cfg.cameras)}: {list(cfg.cameras)}")
        for key, camera in zip(self.depth_keys, cfg.cameras):
            self.create_subscription(Image, f"camera_{camera}/depth/image_raw",
                                     lambda msg, key=key: self._on_image(key, msg), IMAGE_QOS)
        self.matcher = StampMatcher(self.period_ns, cfg.exact_ticks, self.depth_keys)
        self.create_subscription(JointState, "joint_states", self._on_state, STATE_QOS)
        self.create_subscription(PoseStamped, "ee_pose", self._on_pose, STATE_QOS)
        self.command_pub = self.create_publisher(OscCommand, "osc_command", STATE_QOS)

        self._joints = JointIndex(cfg.joint_names)
        self._tool = {"mouth_direction": np.array([1.0, 0.0, 0.0]), "tool_center_point": None, "tool_vertices": None}
        self.acting = Acting(self.agent, self.mode, self.controller_config, NodeLog(self.get_logger()))
        self.latencies = collections.deque(maxlen=5000)
        self.resent = self.rejected_images = 0
        self.create_timer(10.0, self._report)

    # ------------------------------------------------------------------------------ inputs
    def _on_episode(self, msg: Episode) -> None:
        try:
            start = self.episodes.take(msg, sim_now_ns(self.get_clock()))
        except ValueError as err:  # garbage: the episode going on goes on
            self.get_logger().error(str(err))
            return
        self.acting.new_episode(start)
        self.matcher.new_episode(start)
        self.get_logger().info(f"episode {msg.episode_id} (tool {msg.tool!r}, seed {msg.seed}) starts at "
                               f"t={start * 1e-9:.3f} s: the agent resets there")

    def _on_tool(self, msg: ToolGeometry) -> None:
        self._tool, ok = tool_description(msg, self._tool["mouth_direction"])
        if not ok:
            self.get_logger().error("tool geometry with non-finite values: the agent ignores its shape")
        start = stamp_to_ns(msg.header.stamp)
        if self.acting.new_episode(start, announced=False):  # no /episode seen (hardware): the tool starts one
            self.matcher.new_episode(start)
            self.get_logger().info(f"new episode (tool {msg.name!r}): the agent resets at t={start * 1e-9:.3f} s")

    def _on_state(self, msg: JointState) -> None:
        t = stamp_to_ns(msg.header.stamp)
        self.episodes.state(t)
        if self.matcher.add_state(t, msg):
            self._try_act(t)

    def _on_pose(self, msg: PoseStamped) -> None:
        t = stamp_to_ns(msg.header.stamp)
        again = self.matcher.sent_for(t)
        if again is not None:  # the controller asks again: the command may have been lost
            self.command_pub.publish(again)
            self.resent += 1
        elif self.matcher.add_pose(t, msg):
            self._try_act(t)

    def _on_image(self, key: str, msg: Image) -> None:
        try:
            depth = depth_image(msg)
        except ValueError as err:
            self.rejected_images += 1
            self.get_logger().warn(f"rejected {key} image #{self.rejected_images}: {err}", throttle_duration_sec=1.0)
            return
        encoded = depth_observation(depth, self.depth_range)
        for waiting in self.matcher.add_image(key, stamp_to_ns(msg.header.stamp), encoded):
            self._try_act(waiting)

    # ------------------------------------------------------------------------------ acting
    def _try_act(self, t: int) -> None:
        started = time.perf_counter()
        matched = self.matcher.take(t)
        if matched is None:
            return  # waits for the rest of the tick's inputs
        state, pose, depth = matched
        try:
            seen = reading(self._joints, state, pose)
        except ValueError as err:
            seen = err  # no action this tick (the core logs why)
        target = self.acting.act(t, seen, depth, self._tool)
        if target is None:
            return
        msg = osc_command(state.header.stamp, self.base_frame, self.mode, target)
        self.command_pub.publish(msg)
        self.matcher.sent(t, msg)  # for a repeated ee_pose
        if target.action is not None:
            self.latencies.append(time.perf_counter() - started)

    def _report(self, final: bool = False) -> None:
        """Counts and latency: every 10 s while acting, and always at shutdown (final)."""
        if not (self.latencies or final):
            return
        images = f", {self.rejected_images} depth images rejected" if self.depth_keys else ""
        a = self.acting
        text = f"{a.actions} actions ({a.skipped} skipped, {self.resent} resent, {a.refused} non-finite held{images})"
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
