"""Controller node: joint_states and osc_command in, one joint_effort_command per joint state (its
stamp, the controller's status) and the tool point's ee_pose out, over the OSC / IK core
(regolith_osc_controller.osc). Times are the messages' stamps, so it runs under use_sim_time.

The protocol (lockstep with the simulator and the policy, a mounted tool as a new episode, what is
answered when) is docs/interfaces.md's; the decisions are LockstepGate's (regolith_osc_controller.lockstep),
the messages regolith_osc_controller.nodes.messages'. Parameters: config/controller.yaml (ControllerConfig
and ControllerNodeConfig). Bad input never stops it: a rejected command holds the last valid target
with the hold gains, an unusable joint state is answered with a safe torque; on shutdown it sends a
zero torque (g(q) when add_gravity).
"""

from __future__ import annotations

import sys
import time

import numpy as np
import rclpy
from geometry_msgs.msg import PoseStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import JointState

from regolith_msgs.msg import JointEffortCommand, OscCommand, ToolGeometry
from regolith_osc_controller.config import ConfigError, ControllerConfig
from regolith_osc_controller.lockstep import LockstepGate, Verdict
from regolith_osc_controller.nodes.messages import command_target, effort_message, pose_message, tool_payload
from regolith_osc_controller.nodes.parameters import CONTROLLER, ControllerNodeConfig
from regolith_osc_controller.osc import CommandError, Controller, StateError, Status
from regolith_osc_controller.state import JointOrder, PoseHistory
from regolith_ros.parameters import declare_config
from regolith_ros.qos import COMMAND_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import stamp_to_ns

LOG_THROTTLE_S = 1.0
MAX_QUEUED_STATES = 50  # lockstep: more states than this behind a waiting one and it is answered anyway


class ControllerNode(Node):
    def __init__(self, **node_kwargs):
        super().__init__("controller", **node_kwargs)
        self.config = declare_config(self, ControllerConfig, CONTROLLER)  # read-only, checked
        self.node_config = nc = declare_config(self, ControllerNodeConfig, CONTROLLER)
        self.controller = Controller(self.config)
        self.joint_names = list(self.config.joint_names)
        self.gate = LockstepGate(nc.command_lockstep, int(round(1e9 / nc.command_rate_hz)), nc.command_wait_timeout,
                                 nc.command_resend_period, MAX_QUEUED_STATES)
        self.tool_name = ""
        self.effort_pub = self.create_publisher(JointEffortCommand, "joint_effort_command", STATE_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, "ee_pose", STATE_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_state, STATE_QOS)
        self.create_subscription(OscCommand, "osc_command", self._on_command, COMMAND_QOS)
        if nc.follow_tool_geometry:
            self.create_subscription(ToolGeometry, "tool/geometry", self._on_tool, LATCHED_QOS)
        if nc.command_lockstep:  # steady clock: a waiting state stops sim time, and a sim-time timer with it
            self.create_timer(self.gate.timer_period, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._joints = JointOrder(self.joint_names)
        self._poses = PoseHistory.for_config(self.config)  # a command applies to the pose at its stamp
        self._last_state_stamp = None
        self._last_state_ns: int | None = None
        self.states = self.bad_states = self.accepted_commands = self.rejected_commands = self.resets = 0

    def _log(self, level: str, text: str) -> None:
        getattr(self.get_logger(), level)(text, throttle_duration_sec=LOG_THROTTLE_S)

    # ------------------------------------------------------------------------------ joint states
    def _on_joint_state(self, msg: JointState) -> None:
        self.states += 1
        if self.gate.pending is not None:  # lockstep: later states wait behind a held one, in order
            if self.gate.queue(msg):
                self._release_pending()
            return
        self._handle_state(msg)

    def _release_pending(self) -> None:
        """Answer the waiting state, then the states queued behind it (which may wait again)."""
        pending = self.gate.release()
        if pending is not None:
            self._answer(pending.state, pending.q, pending.qd)
        while (state := self.gate.next_queued()) is not None:
            self._handle_state(state)

    def _handle_state(self, msg: JointState) -> None:
        t_ns = stamp_to_ns(msg.header.stamp)
        if self._last_state_ns is not None and t_ns < self._last_state_ns:
            self.gate.time_went_back(t_ns)
        if self.gate.waits_for_command(t_ns):
            try:
                q, qd = self._joints.vectors(msg.name, msg.position, msg.velocity)
                self._send_pose(msg.header.stamp, t_ns, *self.controller.model.tcp_pose(q))  # the policy acts on it
                early = self.gate.hold(msg, t_ns, q, qd, time.monotonic())
                if early is not None:
                    self._on_command(early)  # applies it and answers the held state
                return
            except StateError:
                pass  # answered at once below, with a safe torque
        self._answer(msg)

    def _on_timer(self) -> None:
        resend, timed_out = self.gate.tick(time.monotonic())
        pending = self.gate.pending
        if resend:
            p, R = self._poses.get(pending.t_ns, self.controller.model.tcp_pose(pending.q))
            self._send_pose(pending.state.header.stamp, pending.t_ns, p, R)
            self._log("info", f"no command yet for t={pending.t_ns * 1e-9:.3f} s: ee_pose sent again "
                              f"(resent so far: {self.gate.resent})")
        if timed_out:
            self._log("warn", f"no command for t={pending.t_ns * 1e-9:.3f} s within {self.gate.wait_timeout} s "
                              f"(missed: {self.gate.missed}); answering with the current target")
            self._release_pending()

    def _answer(self, msg: JointState, q=None, qd=None) -> None:
        stamp, tau = msg.header.stamp, None
        try:
            if q is None:
                q, qd = self._joints.vectors(msg.name, msg.position, msg.velocity)
            t_ns = stamp_to_ns(stamp)
            if self._last_state_ns is not None and t_ns < self._last_state_ns:
                self.resets += 1
                self.get_logger().warn(f"joint state time went back from {self._last_state_ns * 1e-9:.3f} s to "
                                       f"{t_ns * 1e-9:.3f} s (new episode?): controller reset, holding the new pose")
                self.controller.reset()
                self._poses.clear()
            tau = self.controller.compute(q, qd, t_ns * 1e-9)
            self._last_state_ns, self._last_state_stamp = t_ns, stamp
            if t_ns not in self._poses:  # (lockstep: sent before the command came)
                self._send_pose(stamp, t_ns, *self.controller.tcp_pose)
        except StateError as err:
            self.bad_states += 1
            self._log("warn", f"unusable joint state #{self.bad_states}: {err}; answering with a safe torque")
        except Exception as err:  # noqa: BLE001 - a bug must not stop the answers the robot waits for
            self.bad_states += 1
            self._log("error", f"controller step failed: {type(err).__name__}: {err}")
        if tau is None:
            tau = self.controller.safe_torque()
        self.effort_pub.publish(effort_message(stamp, self.joint_names, tau, self.controller.status))

    def _send_pose(self, stamp, t_ns: int, p: np.ndarray, R: np.ndarray) -> None:
        self._poses.put(t_ns, p, R)
        self.pose_pub.publish(pose_message(stamp, self.config.base_frame, p, R))

    # ------------------------------------------------------------------------------ tool, commands
    def _on_tool(self, msg: ToolGeometry) -> None:
        """A new tool, a new episode: its payload replaces the configured one (the TCP stays tcp_offset)."""
        try:
            config = self.config.with_payload(*tool_payload(msg))
            config.validate()
        except (ValueError, ConfigError) as err:
            self.get_logger().error(f"ignoring unusable tool geometry {msg.name!r}: {err}")
            return
        previous, self.config, self.controller, self.tool_name = self.controller, config, Controller(config), msg.name
        self.gate.tool_mounted(stamp_to_ns(msg.header.stamp))
        self._poses.clear()
        self.get_logger().info(f"tool {msg.name!r} mounted: TCP {np.round(config.tcp_offset, 4).tolist()} m, "
                               f"payload {msg.mass:.3f} kg")
        if self.gate.pending is not None and self.gate.is_stale(self.gate.pending.t_ns):
            # the previous episode's states still waiting: answered by the old controller, not the new one
            stale = self.gate.release().state
            self.effort_pub.publish(effort_message(stale.header.stamp, self.joint_names, previous.stop_torque(),
                                                   Status.HOLD_TIMEOUT))
            while (state := self.gate.next_queued()) is not None:
                if self.gate.is_stale(stamp_to_ns(state.header.stamp)):
                    self.effort_pub.publish(effort_message(state.header.stamp, self.joint_names,
                                                           previous.stop_torque(), Status.HOLD_TIMEOUT))
                else:
                    self._handle_state(state)

    def _on_command(self, msg: OscCommand) -> None:
        t_ns = stamp_to_ns(msg.header.stamp)
        verdict = self.gate.classify(t_ns, msg, self._last_state_ns)
        if verdict is Verdict.STALE:
            self._log("info", f"command for t={t_ns * 1e-9:.3f} s dropped: it answers the episode before the tool "
                              f"mounted at t={self.gate.tool_stamp_ns * 1e-9:.3f} s (stale so far: {self.gate.stale})")
            return
        if verdict is not Verdict.APPLY:  # a duplicate (applied already) or early (kept for its state)
            return
        ctl = self.controller
        if self.gate.is_pending(t_ns) and ctl.time is None:
            # lockstep, first state of an episode: the command is relative to that (held) state
            ctl.compute(self.gate.pending.q, self.gate.pending.qd, t_ns * 1e-9)
        try:
            try:
                target = command_target(msg, self.config.base_frame)
            except CommandError as err:
                raise ctl.reject(err.reason, str(err)) from None
            ctl.set_command(**target, stamp=t_ns * 1e-9, reference=self._poses.get(t_ns))
            self.accepted_commands += 1
        except CommandError as err:
            self.rejected_commands += 1
            self._log("warn", f"rejected command #{self.rejected_commands} ({err.reason}): {err}; holding the last "
                              f"valid target with safe gains (rejections so far: {dict(ctl.rejections)})")
        except Exception as err:  # noqa: BLE001 - garbage must never take the controller down
            self.rejected_commands += 1
            ctl.reject("internal", str(err))
            self._log("error", f"command handling failed: {type(err).__name__}: {err}")
        if self.gate.applied(t_ns):  # lockstep: the state it answers (valid or not) waits for it
            self._release_pending()

    # ------------------------------------------------------------------------------ shutdown
    def publish_stop(self) -> None:
        """Zero torque (g(q) when add_gravity), answering the latest joint state's stamp."""
        stamp = self._last_state_stamp if self._last_state_stamp is not None else JointEffortCommand().header.stamp
        self.effort_pub.publish(effort_message(stamp, self.joint_names, self.controller.stop_torque(),
                                               Status.HOLD_TIMEOUT))

    def summary(self) -> str:
        ctl, gate = self.controller, self.gate
        return (f"{self.states} joint states ({self.bad_states} unusable), {self.accepted_commands} commands "
                f"accepted, {self.rejected_commands} rejected {dict(ctl.rejections)}, {self.resets} resets, "
                f"{ctl.numerical_faults} numerical faults, {ctl.velocity_guard_steps} steps joint-velocity guarded, "
                f"{gate.missed} commands missed in lockstep ({gate.resent} ee_poses resent, {gate.duplicates} "
                f"duplicate commands ignored, {gate.stale} stale dropped)")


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
        node.get_logger().info(f"controller stopped (zero torque sent): {node.summary()}")


def main(args=None) -> int:
    return run_node(ControllerNode, args, name="controller", on_ready=_ready, on_stop=_stop)


if __name__ == "__main__":
    sys.exit(main())
