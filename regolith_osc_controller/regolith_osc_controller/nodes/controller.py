"""Controller node: the ROS face of the OSC / IK controller core (regolith_osc_controller.osc).

Subscribes joint_states (sensor_msgs/JointState) and osc_command (regolith_msgs/OscCommand);
answers EVERY joint state with one joint_effort_command (regolith_msgs/JointEffortCommand) carrying
that state's header.stamp (lockstep with the simulator) and the controller's status, and publishes
ee_pose (geometry_msgs/PoseStamped, base_frame) of the tool center point. Times come from the
messages' stamps, never from the wall clock, so the node works with use_sim_time.

Parameters (config/controller.yaml, read-only after start): every field of ControllerConfig, and
those of ControllerNodeConfig (regolith_osc_controller.nodes.parameters):
- follow_tool_geometry (true): take the payload from the latched /tool/geometry
  (regolith_msgs/ToolGeometry) whenever a tool is mounted, instead of the static parameters (the TCP
  stays tcp_offset, the tool point of every tool: the tool's own centre point is not the policy's);
- command_lockstep (false): at every joint state whose stamp is a multiple of 1/command_rate_hz,
  answer only once the command stamped with that joint state has arrived (or command_wait_timeout
  wall seconds have passed, counted as a miss), so that a lockstep run is deterministic: the policy
  acts on the state (and ee_pose) at t and its command takes effect at exactly t. The ee_pose of that
  state is published at once, since the policy needs it to act. While it waits, that ee_pose is
  published again every command_resend_period wall seconds (a policy whose reader was not yet
  matched when it first went out, a message lost at start-up, then still gets it; the policy answers
  a repeated pose with the command it already sent, and a command for a stamp already applied is
  ignored, so a repeat never changes the run). A mounted tool starts a new episode: a command
  stamped before the tool geometry's stamp answers the previous episode and is dropped, and a state
  of that episode still waiting is answered by the previous controller, so that neither reaches the
  fresh one (a late answer to the old episode's last state would otherwise prime it).

Bad input never stops the node: a rejected command is counted, logged (throttled) and the core holds
the last valid target with the hold gains; an unusable joint state is still answered, with a safe
torque. On shutdown it publishes a zero torque (g(q) when add_gravity).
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

from regolith_contract.rotations import matrix_quaternion
from regolith_msgs.msg import JointEffortCommand, OscCommand, ToolGeometry
from regolith_osc_controller.config import ConfigError, ControllerConfig
from regolith_osc_controller.lockstep import LockstepGate, Verdict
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
        # read-only, each checked by its rule, the core's config also by itself (values together)
        self.config = declare_config(self, ControllerConfig, CONTROLLER)
        self.node_config = node_config = declare_config(self, ControllerNodeConfig, CONTROLLER)
        self.controller = Controller(self.config)
        self.joint_names = list(self.config.joint_names)
        self.follow_tool_geometry = node_config.follow_tool_geometry
        self.command_lockstep = node_config.command_lockstep
        self.gate = LockstepGate(self.command_lockstep, int(round(1e9 / node_config.command_rate_hz)),
                                 node_config.command_wait_timeout, node_config.command_resend_period,
                                 MAX_QUEUED_STATES)
        self.tool_name = ""

        self.effort_pub = self.create_publisher(JointEffortCommand, "joint_effort_command", STATE_QOS)
        self.pose_pub = self.create_publisher(PoseStamped, "ee_pose", STATE_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_state, STATE_QOS)
        self.create_subscription(OscCommand, "osc_command", self._on_command, COMMAND_QOS)
        if self.follow_tool_geometry:
            self.create_subscription(ToolGeometry, "tool/geometry", self._on_tool, LATCHED_QOS)
        if self.command_lockstep:
            # on the steady clock: with use_sim_time a waiting state stops sim time, so a timer on the
            # node's clock would never fire while it waits
            self.create_timer(self.gate.timer_period, self._on_timer, clock=Clock(clock_type=ClockType.STEADY_TIME))

        self._joints = JointOrder(self.joint_names)
        self._poses = PoseHistory.for_config(self.config)  # a command applies to the pose at its stamp
        self._last_state_stamp = None
        self._last_state_ns: int | None = None
        self.states = 0
        self.bad_states = 0
        self.accepted_commands = 0
        self.rejected_commands = 0
        self.resets = 0

    # ------------------------------------------------------------------------------ joint states
    def _parse_state(self, msg: JointState) -> tuple[np.ndarray, np.ndarray]:
        return self._joints.vectors(msg.name, msg.position, msg.velocity)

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
        stamp = msg.header.stamp
        t_ns = stamp_to_ns(stamp)
        if self._last_state_ns is not None and t_ns < self._last_state_ns:
            self.gate.time_went_back(t_ns)
        if self.gate.waits_for_command(t_ns):
            try:
                q, qd = self._parse_state(msg)
                p, R = self.controller.model.tcp_pose(q)
                self._record_pose(stamp, t_ns, p, R)  # the policy needs it to act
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
            self._record_pose(pending.state.header.stamp, pending.t_ns, p, R)
            self.get_logger().info(f"no command yet for t={pending.t_ns * 1e-9:.3f} s: ee_pose sent again "
                                   f"(resent so far: {self.gate.resent})", throttle_duration_sec=LOG_THROTTLE_S)
        if timed_out:
            self.get_logger().warn(f"no command for t={pending.t_ns * 1e-9:.3f} s within {self.gate.wait_timeout} s "
                                   f"(missed: {self.gate.missed}); answering with the current target",
                                   throttle_duration_sec=LOG_THROTTLE_S)
            self._release_pending()

    def _answer(self, msg: JointState, q=None, qd=None) -> None:
        stamp = msg.header.stamp
        tau = None
        try:
            if q is None:
                q, qd = self._parse_state(msg)
            t_ns = stamp_to_ns(stamp)
            if self._last_state_ns is not None and t_ns < self._last_state_ns:
                self.resets += 1
                self.get_logger().warn(
                    f"joint state time went back from {self._last_state_ns * 1e-9:.3f} s to "
                    f"{t_ns * 1e-9:.3f} s (new episode?): controller reset, holding the new pose")
                self.controller.reset()
                self._poses.clear()
            tau = self.controller.compute(q, qd, t_ns * 1e-9)
            self._last_state_ns = t_ns
            self._last_state_stamp = stamp
            self._publish_pose(stamp, t_ns)
        except StateError as err:
            self.bad_states += 1
            self.get_logger().warn(f"unusable joint state #{self.bad_states}: {err}; answering with a "
                                   f"safe torque", throttle_duration_sec=LOG_THROTTLE_S)
        except Exception as err:  # noqa: BLE001 - a bug must not stop the answers the robot waits for
            self.bad_states += 1
            self.get_logger().error(f"controller step failed: {type(err).__name__}: {err}",
                                    throttle_duration_sec=LOG_THROTTLE_S)
        if tau is None:
            tau = self.controller.safe_torque()
        self._publish_effort(stamp, tau, self.controller.status)

    def _publish_effort(self, stamp, tau: np.ndarray, status: Status) -> None:
        out = JointEffortCommand()
        out.header.stamp = stamp
        out.name = self.joint_names
        out.effort = [float(x) for x in tau]
        out.status = int(status)
        self.effort_pub.publish(out)

    def _publish_pose(self, stamp, t_ns: int) -> None:
        if t_ns in self._poses:
            return  # published already (lockstep: before the command came)
        p, R = self.controller.tcp_pose
        self._record_pose(stamp, t_ns, p, R)

    def _record_pose(self, stamp, t_ns: int, p: np.ndarray, R: np.ndarray) -> None:
        self._poses.put(t_ns, p, R)
        x, y, z, w = matrix_quaternion(R)
        msg = PoseStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self.config.base_frame
        msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in p)
        msg.pose.orientation.x, msg.pose.orientation.y = float(x), float(y)
        msg.pose.orientation.z, msg.pose.orientation.w = float(z), float(w)
        self.pose_pub.publish(msg)

    # ------------------------------------------------------------------------------ commands
    def _on_tool(self, msg: ToolGeometry) -> None:
        """A tool was mounted: its payload replaces the configured one (controller reset); the TCP stays
        tcp_offset, the same tool point for every tool."""
        try:
            inertia = np.asarray(msg.inertia, dtype=float)
            values = [msg.mass, msg.center_of_mass.x, msg.center_of_mass.y, msg.center_of_mass.z]
            if inertia.shape != (9,) or not np.all(np.isfinite(inertia)) or not np.all(np.isfinite(values)) \
                    or msg.mass < 0:
                raise ValueError(f"mass {msg.mass}, inertia {inertia.tolist()}")
            com = (msg.center_of_mass.x, msg.center_of_mass.y, msg.center_of_mass.z)
            config = self.config.with_payload(msg.mass, com, inertia.reshape(3, 3))
            tcp = config.tcp_offset
            config.validate()
        except (ValueError, ConfigError) as err:
            self.get_logger().error(f"ignoring unusable tool geometry {msg.name!r}: {err}")
            return
        previous = self.controller
        self.config = config
        self.controller = Controller(config)
        self.tool_name = msg.name
        self.gate.tool_mounted(stamp_to_ns(msg.header.stamp))
        self._poses.clear()
        self.get_logger().info(f"tool {msg.name!r} mounted: TCP {np.round(tcp, 4).tolist()} m, payload "
                               f"{msg.mass:.3f} kg")
        if self.gate.pending is not None and self.gate.is_stale(self.gate.pending.t_ns):
            # the previous episode's state, still waiting for its command: answer it from the old
            # controller (nothing must wait on it) and go on with the states queued behind it
            stale = self.gate.release().state
            self._publish_effort(stale.header.stamp, previous.stop_torque(), Status.HOLD_TIMEOUT)
            while (state := self.gate.next_queued()) is not None:
                if self.gate.is_stale(stamp_to_ns(state.header.stamp)):
                    self._publish_effort(state.header.stamp, previous.stop_torque(), Status.HOLD_TIMEOUT)
                else:
                    self._handle_state(state)

    def _on_command(self, msg: OscCommand) -> None:
        t_ns = stamp_to_ns(msg.header.stamp)
        verdict = self.gate.classify(t_ns, msg, self._last_state_ns)
        if verdict is Verdict.STALE:
            self.get_logger().info(f"command for t={t_ns * 1e-9:.3f} s dropped: it answers the episode before the "
                                   f"tool mounted at t={self.gate.tool_stamp_ns * 1e-9:.3f} s "
                                   f"(stale so far: {self.gate.stale})", throttle_duration_sec=LOG_THROTTLE_S)
            return
        if verdict is not Verdict.APPLY:  # a duplicate (applied already) or early (kept for its state)
            return
        if self.gate.is_pending(t_ns) and self.controller.time is None:
            # lockstep, first state of an episode: the command is relative to that (held) state
            self.controller.compute(self.gate.pending.q, self.gate.pending.qd, t_ns * 1e-9)
        try:
            self._apply_command(msg)
            self.accepted_commands += 1
        except CommandError as err:
            self.rejected_commands += 1
            self.get_logger().warn(
                f"rejected command #{self.rejected_commands} ({err.reason}): {err}; holding the last "
                f"valid target with safe gains (rejections so far: {dict(self.controller.rejections)})",
                throttle_duration_sec=LOG_THROTTLE_S)
        except Exception as err:  # noqa: BLE001 - garbage must never take the controller down
            self.rejected_commands += 1
            self.controller.reject("internal", str(err))
            self.get_logger().error(f"command handling failed: {type(err).__name__}: {err}",
                                    throttle_duration_sec=LOG_THROTTLE_S)
        # lockstep: the state this command answers may be waiting for it (valid or not: answer it)
        if self.gate.applied(t_ns):
            self._release_pending()

    def _apply_command(self, msg: OscCommand) -> None:
        ctl = self.controller
        # rosidl's setters do not check fixed array lengths: check them here.
        if len(msg.stiffness) != 6 or len(msg.damping_ratio) != 6:
            raise ctl.reject("length", f"stiffness and damping_ratio need 6 values, got "
                                       f"{len(msg.stiffness)} and {len(msg.damping_ratio)}")
        if len(msg.action) not in (0, 6, 12, 18):
            raise ctl.reject("length", f"action needs 0, 6, 12 or 18 values, got {len(msg.action)}")
        if msg.header.frame_id not in ("", self.config.base_frame):
            raise ctl.reject("frame", f"frame_id {msg.header.frame_id!r} is not the base frame "
                                      f"{self.config.base_frame!r}")
        t_ns = stamp_to_ns(msg.header.stamp)
        tr, rot = msg.displacement.translation, msg.displacement.rotation
        ctl.set_command(msg.mode, ((tr.x, tr.y, tr.z), (rot.x, rot.y, rot.z, rot.w)),
                        kp=msg.stiffness, zeta=msg.damping_ratio, stamp=t_ns * 1e-9,
                        reference=self._poses.get(t_ns))

    # ------------------------------------------------------------------------------ shutdown
    def publish_stop(self) -> None:
        """Zero torque (g(q) when add_gravity), answering the latest joint state's stamp."""
        stamp = self._last_state_stamp
        if stamp is None:
            stamp = JointEffortCommand().header.stamp
        self._publish_effort(stamp, self.controller.stop_torque(), Status.HOLD_TIMEOUT)

    def summary(self) -> str:
        return (f"{self.states} joint states ({self.bad_states} unusable), {self.accepted_commands} "
                f"commands accepted, {self.rejected_commands} rejected {dict(self.controller.rejections)}, "
                f"{self.resets} resets, {self.controller.numerical_faults} numerical faults, "
                f"{self.controller.velocity_guard_steps} steps joint-velocity guarded, "
                f"{self.gate.missed} commands missed in lockstep ({self.gate.resent} ee_poses resent, "
                f"{self.gate.duplicates} duplicate commands ignored, {self.gate.stale} stale dropped)")


def _ready(node: ControllerNode) -> None:
    cfg = node.config
    node.get_logger().info(
        f"controller ready: mode {cfg.mode}, {cfg.decoupling} decoupling, add_gravity={cfg.add_gravity}, "
        f"{cfg.control_rate_hz:.0f} Hz, command_timeout {cfg.command_timeout} s, joints {cfg.joint_names}")


def _stop(node: ControllerNode, executor) -> None:
    # the stop torque must still go out after SIGINT / SIGTERM (hence run_node's own signal handling)
    if rclpy.ok():
        node.publish_stop()
        # Let the reliable stop message get acknowledged before the writer goes away.
        deadline = time.monotonic() + 0.3
        while time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        node.get_logger().info(f"controller stopped (zero torque sent): {node.summary()}")


def main(args=None) -> int:
    return run_node(ControllerNode, args, name="controller", on_ready=_ready, on_stop=_stop)


if __name__ == "__main__":
    sys.exit(main())
