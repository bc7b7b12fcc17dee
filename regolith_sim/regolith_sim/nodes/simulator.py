"""Simulator node: the excavation simulation behind the interfaces the real arm speaks.

Hardware-like topics: /clock, joint_states (one per 250 Hz physics step, effort = measured joint
torque), external_joint_torques (with each joint state: effort = the joint torques of the regolith's
wrench on the tool, which a real Franka estimates), consumes joint_effort_command. Simulation-only:
regolith/points (PointCloud2: x, y, z and vx, vy, vz, every cloud period and at each particle-cache
refresh and episode end, the states the metrics read), tool/wrench, reward_terms (each 50 Hz control
step: the task's terms, all but the action-rate one, which the consumer that has the actions
adds), regolith/metrics, the latched episode (regolith_msgs/Episode: id, seed, start stamp, tool and
terrain of the episode starting), and the latched geometry terrain (Heightfield) and tool/geometry
(ToolGeometry, also what the controller and renderer use).
Service reset_episode (regolith_msgs/ResetEpisode). See docs/interfaces.md. Parameters: the fields
of regolith_sim.nodes.parameters.SimulatorConfig (config/simulator.yaml), read-only.

Stepping (parameter `mode`):
- lockstep (default): after publishing the state stamped t, the next physics step waits for the
  effort command stamped t: deterministic whatever the machine load. A command that does not come
  within command_timeout (wall seconds) is logged, counted and answered with a safe hold.
- free_running: steps at real_time_factor x real time with the latest command, as hardware does,
  while it is fresh (regolith_sim.effort_watchdog): it answers a state at most effort_timeout s
  (sim time) old and came at most effort_timeout wall seconds ago. Otherwise, e.g. a controller
  that died, it holds safely until commands resume, as a real arm's driver stops on communication loss.
A safe hold is zero commanded torque plus damping, gravity held (by the simulated robot, or by this
node when robot_compensates_gravity is off). Holds start and end once each in the log and on
diagnostics (diagnostic_msgs/DiagnosticArray: level WARN while holding, with the reason; sent on
every change, at each episode start and with the metrics), in both modes.

Sim time is monotonic across episodes (each episode's MuJoCo clock restarts at 0; an offset is kept),
and each episode starts one control period after the previous one's end, on a control tick.

This node only translates, over ROS-free cores with unit tests: the commands' book (lockstep's
waits, the watchdog, validation) is regolith_sim.effort_commands, the episodes and what is due after
each physics step regolith_sim.session, the stepping thread regolith_sim.stepping, the messages
nodes/simulator_messages.py, the start-up wait for the graph nodes/startup.py; here are the topics
and the service.
"""

from __future__ import annotations

import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2

from regolith_msgs.msg import Episode, ExcavationMetrics, Heightfield, JointEffortCommand, RewardTerms, ToolGeometry
from regolith_msgs.srv import ResetEpisode
from regolith_ros.parameters import declare_config
from regolith_ros.polled import PolledSubscription
from regolith_ros.qos import CLOUD_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import ns_to_stamp, stamp_to_ns
from regolith_sim import session as core
from regolith_sim.effort_commands import EffortCommands
from regolith_sim.nodes import simulator_messages as messages
from regolith_sim.nodes.conversions import heightfield_msg, points_to_cloud, tool_geometry_msg
from regolith_sim.nodes.parameters import SIMULATOR, SimulatorConfig
from regolith_sim.nodes.startup import GraphWait
from regolith_sim.stepping import run_steps
from regolith_sim.task import ExcavationTask


class SimulatorNode(Node):
    def __init__(self):
        super().__init__("simulator")
        # every value checked by its rule (regolith_sim.nodes.parameters) as it is declared, before
        # the task is built and long before anything waits for the graph
        c = self.config = declare_config(self, SimulatorConfig, SIMULATOR)
        self.mode, self.joint_names, self.frame_id = c.mode, list(c.joint_names), c.frame_id
        task_config, sim_config, session_config = core.configs(c)
        self.task = ExcavationTask(task_config, sim_config,
                                   progress=lambda s: self.get_logger().info(s, throttle_duration_sec=2.0))
        self.session = core.SimulationSession(self.task, session_config)
        self.commands = EffortCommands(c.mode, self.joint_names, c.command_timeout, c.effort_timeout)
        self.profile = core.StepProfile()

        pub = self.create_publisher
        self.clock_pub = pub(Clock, "/clock", STATE_QOS)
        self.state_pub = pub(JointState, "joint_states", STATE_QOS)
        self.external_pub = pub(JointState, "external_joint_torques", STATE_QOS)
        self.cloud_pub = pub(PointCloud2, "regolith/points", CLOUD_QOS)
        self.wrench_pub = pub(WrenchStamped, "tool/wrench", STATE_QOS)
        self.reward_pub = pub(RewardTerms, "reward_terms", STATE_QOS)
        self.metrics_pub = pub(ExcavationMetrics, "regolith/metrics", STATE_QOS)
        self.terrain_pub = pub(Heightfield, "terrain", LATCHED_QOS)
        self.tool_pub = pub(ToolGeometry, "tool/geometry", LATCHED_QOS)
        self.episode_pub = pub(Episode, "episode", LATCHED_QOS)
        # taken by the stepping thread itself when it needs the command, not by the executor
        # (regolith_ros.polled says why)
        self.effort_sub = PolledSubscription(self, JointEffortCommand, "joint_effort_command", STATE_QOS,
                                             self._on_effort)
        # only to wait for the policy at start-up: the simulator reads no command of it (the
        # action-rate term is computed where the actions are, docs/interfaces.md)
        self.command_topic = self.resolve_topic_name("osc_command")
        self.create_service(ResetEpisode, "reset_episode", self._on_reset)
        self.status_pub = pub(DiagnosticArray, "diagnostics", STATE_QOS)

        self._spinner: threading.Thread | None = None  # the executor's thread (main)
        # The simulation is touched by the stepping thread and by the reset service (executor
        # thread): _sim_lock serializes them; a reset ends a pending wait for a command (generation).
        self._sim_lock = threading.RLock()
        self._started_up = threading.Event()  # run() has waited for the graph (lockstep) and steps
        self._stop = threading.Event()  # run() replaces it with the one main() sets on SIGINT / SIGTERM

    # ------------------------------------------------------------------------------ inputs
    def _on_effort(self, msg: JointEffortCommand) -> None:
        error = self.commands.receive(msg.name, msg.effort, stamp_to_ns(msg.header.stamp))
        if error:
            self.get_logger().warn(error, throttle_duration_sec=1.0)

    def _on_reset(self, request, response):
        # A reset that comes during the start-up wait (lockstep) must not start its episode yet: the
        # tool geometry it latches would reach a controller that is not matched yet only as a late
        # joiner, which Fast DDS may deliver seconds later, after the first states were answered with
        # the default tool centre point (seen as a different first ee_pose in 1 of 6 graph starts).
        if not self._started_up.wait(timeout=self.config.wait_for_controller + 5.0):
            self.get_logger().warn("reset before the start-up wait ended: starting the episode anyway")
        with self._sim_lock:
            try:
                info = self.start_episode(int(request.seed), request.tool, request.terrain)
                response.success = True
                response.episode_id, response.seed = info["episode_id"], info["seed"]
                response.start_time = ns_to_stamp(self.session.start_ns)
                response.message = f"episode {info['episode_id']}: tool {info['tool']}, terrain {info['terrain']}"
            except (ValueError, KeyError) as err:
                response.success, response.message = False, str(err)
                self.get_logger().warn(f"reset rejected: {err}")
        return response

    # ------------------------------------------------------------------------------ outputs
    def start_episode(self, seed: int, tool: str, terrain: str) -> dict:
        info = self.session.start_episode(seed, tool, terrain)
        self.commands.reset(self.session.start_ns)
        self.effort_sub.wake()  # a stepping thread waiting for the old episode's command starts over
        stamp, send = ns_to_stamp(self.session.start_ns), self.send
        send(self.episode_pub, messages.episode_msg(info, stamp))  # first: what starts, before its parts
        grid = self.task.sim.granular.terrains[0]
        send(self.terrain_pub, heightfield_msg(grid.origin, grid.cell, grid.heights, stamp, self.frame_id))
        send(self.tool_pub, tool_geometry_msg(self.task.episodes[0].tool, stamp, self.config.flange_frame))
        self.publish_cloud(stamp)  # the new pile at the episode's first state: no camera shows the old one
        self.publish_status(stamp)
        # Lockstep determinism needs the controller to mount this tool before it answers the first
        # state: wait until every matched reader has the geometry, then give callbacks a moment.
        for latched in (self.episode_pub, self.tool_pub, self.terrain_pub):
            if not latched.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0)):
                self.get_logger().warn(f"{latched.topic_name}: not acknowledged by all readers within 5 s")
        time.sleep(self.config.episode_start_delay)
        self.get_logger().info(core.episode_started(info))
        return info

    def send(self, publisher, msg) -> None:
        """Publish on this thread. Publishing from a second thread beside the stepping one (an outbox
        tried until 2026-12-25) cost more in GIL hand-overs during the particles' half than it hid:
        13.9 against 11.5 ms of wall time of that half a step (docs/benchmarks.md, "Graph")."""
        try:
            publisher.publish(msg)
        except Exception:  # noqa: BLE001 (a context shut down from outside: nothing can go out)
            if rclpy.ok():
                raise

    def publish_state(self) -> int:
        t_ns = self.session.now_ns()
        stamp = ns_to_stamp(t_ns)
        self.send(self.clock_pub, Clock(clock=stamp))
        state, external = messages.joint_states(self.joint_names, self.task.sim.arms[0], stamp)
        self.send(self.state_pub, state)
        self.send(self.external_pub, external)
        return t_ns

    def publish_cloud(self, stamp) -> None:
        granular = self.task.sim.granular
        self.send(self.cloud_pub, points_to_cloud(granular.env_positions(0), stamp, self.frame_id,
                                                  velocities=granular.env_velocities(0)))

    def publish_status(self, stamp) -> None:
        """The robot's status on diagnostics: whether it applies effort commands or holds, and why."""
        self.send(self.status_pub, messages.status_msg(*self.commands.status(), stamp))

    def publish_outputs(self, out: core.StepOutputs) -> None:
        """What the session says is due after a physics step, in this order (a recording's)."""
        stamp = ns_to_stamp(out.stamp_ns)
        self.send(self.wrench_pub, messages.wrench_msg(self.task.sim.last_tool_wrench[0], stamp,
                                                       self.frame_id))
        if out.terms is not None:
            self.send(self.reward_pub, messages.reward_msg(out.terms, self.session.episode_info["episode_id"],
                                                           stamp))
        if out.cloud:
            self.publish_cloud(stamp)
        if out.metrics is not None:
            self.send(self.metrics_pub, messages.metrics_msg(out.metrics, stamp, out.episode_done))
            if out.episode_done:
                self.get_logger().info(core.episode_done(out.metrics))
            else:
                self.publish_status(stamp)

    # ------------------------------------------------------------------------------ stepping
    def command_for(self, t_ns: int, generation: int):
        """The effort command answering the state stamped t_ns; None if a reset came meanwhile."""
        tau, transition = self.commands.command_for(t_ns, generation, self.session.hold_torque,
                                                    lambda: not rclpy.ok() or self._stop.is_set(), self.effort_sub.take)
        if transition is not None:  # a hold starts or ends: once in the log, and on diagnostics at once
            if transition.holding:  # (rclpy wants one severity per call site)
                self.get_logger().warn(transition.message)
            else:
                self.get_logger().info(transition.message)
            self.publish_status(ns_to_stamp(round(transition.time * 1e9)))
        return tau

    def run(self, stop: threading.Event) -> None:
        self._stop = stop
        if self.mode == "lockstep":
            graph = GraphWait(self, self.config, self.state_pub, self.effort_sub, self.command_topic,
                              self.clock_pub, (self.wrench_pub, self.external_pub, self.reward_pub,
                                               self.metrics_pub, self.cloud_pub, self.status_pub))
            missing = graph.wait(stop, rclpy.ok)
            if missing:
                self.get_logger().warn(missing)
        self._started_up.set()
        period = self.task.sim.dt / self.config.real_time_factor if self.mode == "free_running" else None
        run_steps(self, self.session, self.commands, self._sim_lock, lambda: stop.is_set() or not rclpy.ok(),
                  self.profile, self.config.tool, self.config.terrain, period)
        self.publish_state()  # the final state, so nodes see the episode's end

    def destroy_node(self):
        # after run_node's executor.shutdown: its spinning thread ends before the node goes (a thread
        # still in rclpy at exit aborts the process: "terminate called without an active exception")
        if self._spinner is not None:
            self._spinner.join(timeout=2.0)
        self.effort_sub.destroy()  # (run() has returned: the stepping thread takes no more)
        super().destroy_node()


def _run(node: SimulatorNode, executor, stop: threading.Event) -> int:
    # The executor (the reset service, the parameter services) on its own thread, the physics loop
    # and its effort commands (regolith_ros.polled) on this one; a single-threaded executor: rclpy's
    # multi-threaded one costs several ms per message.
    node._spinner = threading.Thread(target=executor.spin, daemon=True)
    node._spinner.start()
    node.get_logger().info(f"simulating at {1 / node.task.sim.dt:.0f} Hz ({node.mode}), "
                           f"{node.task.sim_config.granular.particles_per_env} particles")
    node.run(stop)
    node.get_logger().info(core.stopped(node.session, node.commands))
    node.get_logger().info(node.profile.summary(node.session.steps))
    time.sleep(0.5)  # let the last reliable messages go out
    return 0


def main(args=None) -> int:
    # Own signal handling (run_node's): rclpy's default handler shuts the context down at once, while
    # the physics loop may be publishing or a reset callback still running (the simulator died with
    # SIGSEGV on SIGINT once in a clean CI run). A stop request ends the loop at the next step; a
    # reset in progress (it waits for its latched messages to be acknowledged) ends before the
    # executor (shutdown_timeout).
    return run_node(SimulatorNode, args, name="simulator", spin=_run, shutdown_timeout=6.0, stream=sys.stdout)


if __name__ == "__main__":
    main()
