"""Controller node: joint_states and osc_command in, one joint_effort_command per joint state (its
stamp, the controller's status) and the tool point's ee_pose out, over the OSC / IK core
(regolith_osc_controller.osc). Times are the messages' stamps, so it runs under use_sim_time.

What is answered when (lockstep with the simulator and the policy, a new episode from /episode or,
where none comes, from a mounted tool, bad input) is ControllerSession's
(regolith_osc_controller.session), the protocol docs/interfaces.md's, the messages
regolith_osc_controller.nodes.messages'; this node only translates. Parameters: config/controller.yaml
(ControllerConfig and ControllerNodeConfig). On shutdown it sends a zero torque (g(q) when add_gravity).
"""

from __future__ import annotations

import sys
import time

import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from regolith_msgs.msg import Episode, JointEffortCommand, OscCommand, ToolGeometry
from regolith_osc_controller.config import ControllerConfig
from regolith_osc_controller.nodes.messages import command_target, effort_message, pose_message, tool_payload
from regolith_osc_controller.nodes.parameters import CONTROLLER, ControllerNodeConfig
from regolith_osc_controller.osc import Status
from regolith_osc_controller.session import CommandIn, ControllerSession, StateIn
from regolith_ros.episodes import EpisodeAnnouncements, sim_now_ns
from regolith_ros.logs import NodeLog
from regolith_ros.parameters import declare_config
from regolith_ros.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import stamp_to_ns

LOG_THROTTLE_S = 1.0


class ControllerNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("controller", **node_kwargs)
        config = declare_config(self, ControllerConfig, CONTROLLER)  # read-only, checked
        self.node_config = nc = declare_config(self, ControllerNodeConfig, CONTROLLER)
        self.joint_names = list(config.joint_names)
        self._log = NodeLog(self.get_logger(), LOG_THROTTLE_S)
        self.session = ControllerSession(config, nc, self._send_effort, self._send_pose, self._log)
        self.effort_pub = self.create_publisher(JointEffortCommand, "joint_effort_command", STATE_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, "ee_pose", STATE_QOS)
        # first: an episode (or its tool) and its first state both waiting are taken in creation order
        self.episodes = EpisodeAnnouncements()  # which /episode messages are taken (garbage is not)
        self.create_subscription(Episode, "episode", self._on_episode, LATCHED_QOS)
        if nc.follow_tool_geometry:
            self.create_subscription(ToolGeometry, "tool/geometry", self._on_tool, LATCHED_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_state, STATE_QOS)
        self.create_subscription(OscCommand, "osc_command", self._on_command, COMMAND_QOS)
        if nc.command_lockstep:  # steady clock: a waiting state stops sim time, and a sim-time timer with it
            self.create_timer(self.session.gate.timer_period, self.session.timer,
                              clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def config(self) -> ControllerConfig:
        return self.session.config  # (its payload the mounted tool's)

    @property
    def controller(self):
        return self.session.controller

    # ------------------------------------------------------------------------------ messages in
    def _on_joint_state(self, msg: JointState) -> None:
        self.episodes.state(stamp_to_ns(msg.header.stamp))
        self.session.joint_state(StateIn(msg.header.stamp, stamp_to_ns(msg.header.stamp), msg.name, msg.position,
                                         msg.velocity))

    def _on_command(self, msg: OscCommand) -> None:
        try:
            target, error = command_target(msg, self.config.base_frame), None
        except Exception as err:  # noqa: BLE001 - a rejection, counted when the command is applied
            target, error = None, err
        self.session.command(CommandIn(stamp_to_ns(msg.header.stamp), target, error))

    def _on_episode(self, msg: Episode) -> None:
        try:
            start = self.episodes.take(msg, sim_now_ns(self.get_clock()))
        except ValueError as err:  # garbage: the episode going on goes on
            self.get_logger().error(str(err))
            return
        self.session.new_episode(start, f"episode {msg.episode_id} (tool {msg.tool!r})")

    def _on_tool(self, msg: ToolGeometry) -> None:
        try:
            payload = tool_payload(msg)
        except ValueError as err:
            payload = err
        self.session.mount_tool(msg.name, stamp_to_ns(msg.header.stamp), payload)

    # ------------------------------------------------------------------------------ messages out
    def _send_effort(self, stamp, tau, status: Status) -> None:
        self.effort_pub.publish(effort_message(stamp, self.joint_names, tau, status))

    def _send_pose(self, stamp, p, R) -> None:
        self.pose_pub.publish(pose_message(stamp, self.config.base_frame, p, R))

    def publish_stop(self) -> None:
        """Zero torque (g(q) when add_gravity), answering the latest joint state's stamp."""
        stamp = self.session.last_state_stamp
        self._send_effort(JointEffortCommand().header.stamp if stamp is None else stamp,
                          self.controller.stop_torque(), Status.HOLD_TIMEOUT)


def _ready(node: ControllerNode) -> None:
    cfg = node.config
    node.get_logger().info(f"controller ready: mode {cfg.mode}, {cfg.decoupling} decoupling, add_gravity="
                           f"{cfg.add_gravity}, {cfg.physics_rate_hz:.0f} Hz, command_timeout {cfg.command_timeout} "
                           f"s, joints {cfg.joint_names}")


def _stop(node: ControllerNode, executor) -> None:
    # the stop torque must still go out after SIGINT / SIGTERM (hence run_node's own signal handling)
    if rclpy.ok():
        node.publish_stop()
        deadline = time.monotonic() + 0.3  # the reliable stop acknowledged before the writer goes
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        node.get_logger().info(f"controller stopped (zero torque sent): {node.session.summary()}")


def main(args=None) -> int:
    return run_node(ControllerNode, args, name="controller", on_ready=_ready, on_stop=_stop)


if __name__ == "__main__":
    sys.exit(main())
