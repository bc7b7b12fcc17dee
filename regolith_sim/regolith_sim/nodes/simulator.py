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
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import WrenchStamped
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState, PointCloud2

from regolith_msgs.msg import Episode, ExcavationMetrics, Heightfield, JointEffortCommand, RewardTerms, ToolGeometry
from regolith_msgs.srv import ResetEpisode
from regolith_ros.qos import CLOUD_QOS, LATCHED_QOS, STATE_QOS
from regolith_ros.run import run_node
from regolith_ros.stamps import ns_to_stamp, stamp_to_ns
from regolith_sim.effort_watchdog import EffortWatchdog, Transition
from regolith_sim.granular import GranularConfig
from regolith_sim.loop import ControlLoop, EpisodeClock, Every
from regolith_sim.nodes.conversions import heightfield_msg, points_to_cloud, tool_geometry_msg
from regolith_sim.nodes.outbox import Outbox
from regolith_sim.nodes.parameters import SIMULATOR, SimulatorConfig, declare_config
from regolith_sim.simulation import SimConfig
from regolith_sim.task import METRIC_NAMES, SIM_REWARD_TERMS, ExcavationTask, TaskConfig, episode_seed

HOLD_DAMPING_SHARE = 0.5  # of a joint's inertia per physics step: the hold's damping at most


class SimulatorNode(Node):
    def __init__(self):
        super().__init__("simulator")
        # every value checked by its rule (regolith_sim.nodes.parameters) as it is declared, before
        # the task is built and long before anything waits for the graph
        c = self.config = declare_config(self, SimulatorConfig, SIMULATOR)
        self.mode, self.command_timeout, self.effort_timeout = c.mode, c.command_timeout, c.effort_timeout
        self.joint_names, self.frame_id = list(c.joint_names), c.frame_id
        self.cloud_period, self.metrics_period = 1.0 / c.pointcloud_rate, 1.0 / c.metrics_rate
        granular = GranularConfig(particles_per_env=c.particles, substeps=c.substeps, iterations=c.iterations)
        task_config = TaskConfig(episode_duration=c.episode_duration, terrain_pool=tuple(c.terrain_pool),
                                 flat=c.flat_terrain, randomize_material=c.randomize_material,
                                 particle_term_interval=c.particle_term_interval)
        sim_config = SimConfig(num_envs=1, physics_rate_hz=c.physics_rate_hz, granular=granular,
                               device=c.device or None)
        sim_config = dataclasses.replace(sim_config, arm=dataclasses.replace(
            sim_config.arm, robot_compensates_gravity=c.robot_compensates_gravity))
        self.task = ExcavationTask(task_config, sim_config,
                                   progress=lambda s: self.get_logger().info(s, throttle_duration_sec=2.0))
        self.loop = ControlLoop(self.task)
        self.clock = EpisodeClock(round(1e9 * self.task.dt_control))

        self.clock_pub = self.create_publisher(Clock, "/clock", STATE_QOS)
        self.state_pub = self.create_publisher(JointState, "joint_states", STATE_QOS)
        self.external_pub = self.create_publisher(JointState, "external_joint_torques", STATE_QOS)
        self.cloud_pub = self.create_publisher(PointCloud2, "regolith/points", CLOUD_QOS)
        self.wrench_pub = self.create_publisher(WrenchStamped, "tool/wrench", STATE_QOS)
        self.reward_pub = self.create_publisher(RewardTerms, "reward_terms", STATE_QOS)
        self.metrics_pub = self.create_publisher(ExcavationMetrics, "regolith/metrics", STATE_QOS)
        self.terrain_pub = self.create_publisher(Heightfield, "terrain", LATCHED_QOS)
        self.tool_pub = self.create_publisher(ToolGeometry, "tool/geometry", LATCHED_QOS)
        self.episode_pub = self.create_publisher(Episode, "episode", LATCHED_QOS)
        self.effort_sub = self.create_subscription(JointEffortCommand, "joint_effort_command", self._on_effort,
                                                   STATE_QOS)
        # only to wait for the policy at start-up: the simulator reads no command of it (the
        # action-rate term is computed where the actions are, docs/interfaces.md)
        self.command_topic = self.resolve_topic_name("osc_command")
        self.create_service(ResetEpisode, "reset_episode", self._on_reset)
        self.status_pub = self.create_publisher(DiagnosticArray, "diagnostics", STATE_QOS)

        # lockstep: every message goes out through one publishing thread, in order, off the stepping
        # thread (free running publishes on it, nodes/outbox.py says why)
        self.outbox = Outbox(threaded=self.mode == "lockstep")
        self._spinner: threading.Thread | None = None  # the executor's thread (main)
        self._lock = threading.Condition()
        self.watchdog = EffortWatchdog(self.effort_timeout if self.mode == "free_running" else self.command_timeout)
        self._answers: dict[int, np.ndarray] = {}
        # The simulation is touched by the stepping thread and by the reset service (executor
        # thread): _sim_lock serializes them; a reset bumps _generation so a pending wait for an
        # effort command of the old episode gives up.
        self._sim_lock = threading.RLock()
        self._generation = 0
        self.episode_info: dict = {}
        self.finished_episodes: list[dict] = []
        self.missed_commands = 0
        self.rejected_commands = 0
        self.steps = 0
        # lockstep's profile: wall s waiting for effort commands [between ticks, at control ticks]
        # (the policy answers those first) and the steps of each; wall s publishing the state, in
        # the particles' half and in the arms' half with its outputs
        self.waited = np.zeros(2)
        self.waited_steps = np.zeros(2, dtype=int)
        self.spent = {"state": 0.0, "particles": 0.0, "arms and outputs": 0.0}
        self._cloud_stamp_ns: int | None = None  # the last cloud's stamp (one cloud per state at most)
        self._started_up = threading.Event()  # run() has waited for the graph (lockstep) and steps
        self._stop = threading.Event()  # run() replaces it with the one main() sets on SIGINT / SIGTERM

    # ------------------------------------------------------------------------------ inputs
    def _on_effort(self, msg: JointEffortCommand) -> None:
        try:
            if list(msg.name) != self.joint_names:
                raise ValueError(f"joint names {list(msg.name)} != {self.joint_names}")
            tau = np.asarray(msg.effort, dtype=float)
            if tau.shape != (7,) or not np.all(np.isfinite(tau)):
                raise ValueError(f"effort must be 7 finite values, got {list(msg.effort)}")
        except ValueError as err:
            self.rejected_commands += 1
            self.get_logger().warn(f"rejected effort command #{self.rejected_commands}: {err}",
                                   throttle_duration_sec=1.0)
            return
        with self._lock:
            if self.mode == "lockstep":
                self._answers[stamp_to_ns(msg.header.stamp)] = tau
            else:
                self.watchdog.receive(tau, stamp_to_ns(msg.header.stamp) * 1e-9, time.monotonic())
            self._lock.notify_all()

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
                response.start_time = ns_to_stamp(self._episode_start_ns)
                response.message = f"episode {info['episode_id']}: tool {info['tool']}, terrain {info['terrain']}"
            except (ValueError, KeyError) as err:
                response.success, response.message = False, str(err)
                self.get_logger().warn(f"reset rejected: {err}")
        return response

    # ------------------------------------------------------------------------------ episodes
    def now_ns(self) -> int:
        return self.clock.now_ns(self.task.sim.arms[0].time)

    def start_episode(self, seed: int, tool: str, terrain: str) -> dict:
        end_ns = self.now_ns() if self.episode_info else None
        info = self.task.reset(0, seed=seed, tool=tool, terrain=terrain)
        # on the first control tick after the last one's end (a reset may come mid-step)
        self.clock.start(end_ns, self.task.sim.arms[0].time)
        self.loop.restart()
        self.episode_info = info
        self._episode_start_ns = self.now_ns()
        self._metrics_due = Every(self.metrics_period)
        with self._lock:
            self._answers.clear()
            self._generation += 1
            self.watchdog.reset(self._episode_start_ns * 1e-9)
            self._lock.notify_all()
        stamp = ns_to_stamp(self.now_ns())
        ep = self.task.episodes[0]
        episode = Episode(episode_id=info["episode_id"], seed=info["seed"], tool=info["tool"], terrain=info["terrain"])
        episode.header.stamp = stamp
        self.outbox.send(self.episode_pub, episode)  # first: what starts now, before the things it consists of
        terrain_grid = self.task.sim.granular.terrains[0]
        self.outbox.send(self.terrain_pub, heightfield_msg(terrain_grid.origin, terrain_grid.cell,
                                                           terrain_grid.heights, stamp, self.frame_id))
        self.outbox.send(self.tool_pub, tool_geometry_msg(ep.tool, stamp, self.config.flange_frame))
        # the new pile at the episode's first state, so that no camera shows the old one (clouds then
        # follow every cloud period of episode time, on control ticks when the period is a multiple)
        self.publish_cloud(stamp)
        self._cloud_due = Every(self.cloud_period, first=self.cloud_period)
        self.publish_status(stamp)
        # Lockstep determinism needs the controller to mount this tool before it answers the first
        # state: wait until every matched reader has the geometry, then give callbacks a moment.
        self.outbox.flush(timeout=5.0)
        for pub in (self.episode_pub, self.tool_pub, self.terrain_pub):
            if not pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0)):
                self.get_logger().warn(f"{pub.topic_name}: not acknowledged by all readers within 5 s")
        time.sleep(self.config.episode_start_delay)
        self.get_logger().info(f"episode {info['episode_id']}: seed {info['seed']}, tool {info['tool']}, terrain "
                               f"{info['terrain']}, density {info['density']:.0f}, friction {info['friction']:.2f}, "
                               f"cohesion {info['cohesion']:.3f}, gravity {info['gravity']:.4f}")
        return info

    # ------------------------------------------------------------------------------ outputs
    def publish_state(self) -> int:
        t_ns = self.now_ns()
        stamp = ns_to_stamp(t_ns)
        self.outbox.send(self.clock_pub, Clock(clock=stamp))
        arm = self.task.sim.arms[0]
        msg = JointState()
        msg.header.stamp = stamp
        msg.name = self.joint_names
        msg.position = arm.q.tolist()
        msg.velocity = arm.qd.tolist()
        msg.effort = arm.tau_measured.tolist()
        self.outbox.send(self.state_pub, msg)
        external = JointState()
        external.header.stamp = stamp
        external.name = self.joint_names
        external.effort = arm.tau_external.tolist()
        self.outbox.send(self.external_pub, external)
        return t_ns

    def publish_cloud(self, stamp) -> None:
        granular = self.task.sim.granular
        self.outbox.send(self.cloud_pub, points_to_cloud(granular.env_positions(0), stamp, self.frame_id,
                                                         velocities=granular.env_velocities(0)))
        self._cloud_stamp_ns = stamp_to_ns(stamp)

    def publish_wrench(self, stamp) -> None:
        w = self.task.sim.last_tool_wrench[0]
        msg = WrenchStamped()
        msg.header.stamp = stamp
        msg.header.frame_id = self.frame_id
        msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z = (float(v) for v in w[:3])
        msg.wrench.torque.x, msg.wrench.torque.y, msg.wrench.torque.z = (float(v) for v in w[3:])
        self.outbox.send(self.wrench_pub, msg)

    def publish_status(self, stamp) -> None:
        """The robot's status on diagnostics: whether it applies effort commands or holds, and why."""
        dog = self.watchdog
        status = DiagnosticStatus(name="simulator: effort commands", hardware_id="panda (simulated)")
        status.level = DiagnosticStatus.WARN if dog.reported else DiagnosticStatus.OK  # (not for the start's wait)
        status.message = f"holding: {dog.reason}" if dog.holding else "applying effort commands"
        timeout = ("effort_timeout", self.effort_timeout) if self.mode == "free_running" else \
            ("command_timeout", self.command_timeout)
        values = {"mode": self.mode, "holding": dog.holding, "holds": dog.holds, "held_steps": dog.held_steps,
                  timeout[0]: timeout[1], "missed_commands": self.missed_commands,
                  "rejected_commands": self.rejected_commands}
        status.values = [KeyValue(key=k, value=str(v).lower() if isinstance(v, bool) else str(v))
                         for k, v in values.items()]
        msg = DiagnosticArray(status=[status])
        msg.header.stamp = stamp
        self.outbox.send(self.status_pub, msg)

    def report(self, transition: Transition | None) -> None:
        """A hold that starts or ends: once in the log, and on diagnostics at once."""
        if transition is None:
            return
        if transition.holding:  # (rclpy wants one severity per call site)
            self.get_logger().warn(transition.message)
        else:
            self.get_logger().info(transition.message)
        self.publish_status(ns_to_stamp(round(transition.time * 1e9)))

    def hold_torque(self) -> np.ndarray:
        """The safe hold, lockstep's and the watchdog's: damping, gravity held (the robot compensates
        it, or this adds it). The damping is hold_damping, but at most half a joint's inertia per
        physics step: an explicit -d qd torque on the light wrist (M_ii about 0.01 kg m^2) with d
        = 5 Nm s/rad would overshoot every step and shake it ever faster."""
        arm = self.task.sim.arms[0]
        damping = np.minimum(self.config.hold_damping, HOLD_DAMPING_SHARE * np.diag(arm.mass_matrix) / self.task.sim.dt)
        hold = -damping * arm.qd
        return hold if self.task.sim_config.arm.robot_compensates_gravity else hold + arm.bias_torque

    def publish_metrics(self, stamp, done: bool = False) -> dict:
        m = self.task.metrics(0)
        msg = ExcavationMetrics()
        msg.header.stamp = stamp
        for key in ("episode_id", "particle_count", "episode_time", *METRIC_NAMES):
            setattr(msg, key, type(getattr(msg, key))(m[key]))
        msg.episode_done = done
        self.outbox.send(self.metrics_pub, msg)
        return m

    # ------------------------------------------------------------------------------ stepping
    def _command_for(self, t_ns: int, generation: int) -> np.ndarray | None:
        """The effort command answering the state stamped t_ns; None if a reset came meanwhile."""
        if self.mode == "free_running":
            with self._lock:
                tau, transition = self.watchdog.select(t_ns * 1e-9, time.monotonic(), self.hold_torque())
            self.report(transition)
            return tau
        deadline = time.monotonic() + self.command_timeout
        tau = None
        with self._lock:
            while t_ns not in self._answers:
                if self._generation != generation:
                    return None
                remaining = deadline - time.monotonic()
                if not rclpy.ok() or self._stop.is_set():  # shutting down: hold, count no miss
                    return self.hold_torque()
                if remaining <= 0:
                    self.missed_commands += 1
                    transition = self.watchdog.missed(t_ns * 1e-9, f"no effort command for t={t_ns * 1e-9:.3f} s "
                                                                   f"within command_timeout {self.command_timeout} s")
                    break
                self._lock.wait(min(remaining, 0.1))
            else:
                tau = self._answers.pop(t_ns)
                for stale in [k for k in self._answers if k < t_ns]:
                    del self._answers[stale]
                transition = self.watchdog.applied(t_ns * 1e-9)
        self.report(transition)
        return self.hold_torque() if tau is None else tau

    def _wait_for_controller(self, stop: threading.Event) -> None:
        deadline = time.monotonic() + self.config.wait_for_controller
        while time.monotonic() < deadline and not stop.is_set() and rclpy.ok():
            # matched (DDS-level) readers and writers, not just discovered ones: a message published
            # before its reader is matched is lost to it, and lockstep would wait for its answer
            ready = (self.state_pub.get_subscription_count() >= self.config.wait_for_subscribers
                     and self.effort_sub.get_publisher_count() > 0
                     and (not self.config.wait_for_policy or self.count_publishers(self.command_topic) > 0))
            if ready and self.config.wait_for_recorder:
                ready = all(pub.get_subscription_count() > 0 for pub in
                            (self.clock_pub, self.wrench_pub, self.external_pub, self.reward_pub, self.metrics_pub,
                             self.cloud_pub, self.status_pub))
                # The recorder subscribes to a topic only once it has discovered its writer, which can
                # lag the simulator's own discovery of that writer by seconds (a CI bag lost its first
                # 0.75 s of effort commands); without /clock it drops everything (no sim time yet).
                ready = ready and all(self._recorder_listens(topic) for topic in self._recorded_topics())
            if ready:
                return
            time.sleep(0.05)
        self.get_logger().warn(f"{self.count_subscribers('joint_states')} of {self.config.wait_for_subscribers} "
                               "joint_states "
                               f"subscribers, {self.effort_sub.get_publisher_count()} controller(s) and "
                               f"{self.count_publishers(self.command_topic)} policies matched "
                               + (f"(recorder '{self.config.recorder_node}' missing on: "
                                  f"{[t for t in self._recorded_topics() if not self._recorder_listens(t)]}) "
                                  if self.config.wait_for_recorder else "")
                               + f"within {self.config.wait_for_controller} s; starting anyway")

    def _recorded_topics(self) -> list[str]:
        topics = [self.clock_pub.topic_name, self.effort_sub.topic_name]
        return topics + [self.command_topic] if self.config.wait_for_policy else topics

    def _recorder_listens(self, topic: str) -> bool:
        return any(info.node_name == self.config.recorder_node for info in self.get_subscriptions_info_by_topic(topic))

    def _auto_seed(self) -> int:
        """The next episode's seed when no reset request names one: episode e of a run with base seed
        s gets episode_seed(s, 0, e), as in the in-process environment; s < 0 draws a fresh one."""
        return -1 if self.config.seed < 0 else episode_seed(self.config.seed, 0, len(self.finished_episodes))

    def run(self, stop: threading.Event) -> None:
        self._stop = stop
        sim = self.task.sim
        if self.mode == "lockstep":
            self._wait_for_controller(stop)
        self._started_up.set()
        with self._sim_lock:
            if not self.episode_info:  # a reset request may have started the first episode already
                self.start_episode(self._auto_seed(), self.config.tool, self.config.terrain)
        period = sim.dt / self.config.real_time_factor
        next_wall = time.monotonic()
        while not stop.is_set() and rclpy.ok():
            with self._sim_lock:
                generation = self._generation
                began = time.perf_counter()
                t_ns = self.publish_state()
                tick = int(self.loop.at_control_tick)
                # the particles' half of the step needs no torques: it runs while the controller
                # answers this state (Warp's kernels release the GIL), hiding the round trip
                published = time.perf_counter()
                self.loop.begin_physics_step()
                stepped = time.perf_counter()
            tau = self._command_for(t_ns, generation)
            answered = time.perf_counter()
            self.spent["state"] += published - began
            self.spent["particles"] += stepped - published
            self.waited[tick] += answered - stepped
            self.waited_steps[tick] += 1
            with self._sim_lock:
                if tau is None or generation != self._generation:
                    continue  # a reset came in between: start over from the new episode's state
                done = self._step(tau) == "done"
            self.spent["arms and outputs"] += time.perf_counter() - answered
            if done:
                break
            if self.mode == "free_running":
                next_wall += period
                delay = next_wall - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                else:
                    next_wall = time.monotonic()  # fell behind: no burst to catch up
        self.publish_state()  # the final state, so nodes see the episode's end
        self.outbox.flush(timeout=5.0)

    def destroy_node(self):
        # after run_node's executor.shutdown: its spinning thread ends before the node goes (a thread
        # still in rclpy at exit aborts the process: "terminate called without an active exception")
        if self._spinner is not None:
            self._spinner.join(timeout=2.0)
        self.outbox.close()  # what is queued goes out first
        super().destroy_node()

    def _step(self, tau: np.ndarray) -> str:
        """One physics step and everything due after it; 'done' when the last episode has ended."""
        control = self.loop.end_physics_step(tau[None], [0])  # after begin_physics_step (see run)
        self.steps += 1
        stamp = ns_to_stamp(self.now_ns())
        self.publish_wrench(stamp)
        episode_t = (self.now_ns() - self._episode_start_ns) * 1e-9
        if control is not None:
            terms = control.terms[0]
            reward = RewardTerms(names=list(SIM_REWARD_TERMS), values=[terms[n] for n in SIM_REWARD_TERMS],
                                 total=float(sum(terms.values())), episode_id=self.episode_info["episode_id"])
            reward.header.stamp = stamp
            self.outbox.send(self.reward_pub, reward)
        sampled, truncated = (control.sampled[0], control.truncated[0]) if control is not None else (False, False)
        if self._cloud_due.due(episode_t):
            self.publish_cloud(stamp)
        # the states the metrics read go into the cloud too, whatever its rate: the cache refreshes and
        # the episode's end, so that a recording gives the same metrics (regolith_bringup.metrics)
        if (sampled or truncated) and self._cloud_stamp_ns != stamp_to_ns(stamp):
            self.publish_cloud(stamp)
        if truncated:
            metrics = self.publish_metrics(stamp, done=True)
            self.finished_episodes.append(dict(self.episode_info, **metrics))
            self.get_logger().info(
                f"episode {metrics['episode_id']} done: volume {metrics['excavated_volume']:.4f} L, dust "
                f"{metrics['dust']:.3f} (paper's reading {metrics['dust_paper']:.3f}), jerk "
                f"{metrics['jerk_mean_squared']:.3f}")
            if self.config.episodes and len(self.finished_episodes) >= self.config.episodes:
                return "done"
            self.start_episode(self._auto_seed(), self.config.tool, self.config.terrain)
        elif self._metrics_due.due(episode_t):
            self.publish_metrics(stamp)
            self.publish_status(stamp)
        return "running"


def _run(node: SimulatorNode, executor, stop: threading.Event) -> int:
    # The executor (effort commands, the reset service) on its own thread, the physics loop on this
    # one; a single-threaded executor: rclpy's multi-threaded one costs several ms per message,
    # which lockstep pays twice per physics step.
    node._spinner = threading.Thread(target=executor.spin, daemon=True)
    node._spinner.start()
    node.get_logger().info(f"simulating at {1 / node.task.sim.dt:.0f} Hz ({node.mode}), "
                           f"{node.task.sim_config.granular.particles_per_env} particles")
    node.run(stop)
    node.get_logger().info(f"stopped after {node.steps} steps, {len(node.finished_episodes)} episodes, "
                           f"{node.missed_commands} missed and {node.rejected_commands} rejected commands, "
                           f"{node.watchdog.held_steps} steps held ({node.watchdog.holds} holds)")
    wait_ms = 1e3 * node.waited / np.maximum(node.waited_steps, 1)
    node.get_logger().info("a step (ms): " + ", ".join(f"{k} {1e3 * v / max(node.steps, 1):.2f}"
                                                       for k, v in node.spent.items())
                           + f"; waited for the effort command {wait_ms[1]:.2f} at control ticks, "
                           f"{wait_ms[0]:.2f} between")
    node.outbox.flush(timeout=5.0)
    time.sleep(0.5)  # let the last reliable messages go out
    return 0


def main(args=None) -> int:
    # Own signal handling (run_node's): rclpy's default handler shuts the context down at once, while
    # the physics loop may be publishing or a reset callback still running (the simulator died with
    # SIGSEGV on SIGINT once in a clean CI run). A stop request ends the loop at the next step; a
    # reset in progress (it waits for its latched messages to be acknowledged) ends before the
    # executor (shutdown_timeout), then the outbox publishes what is left.
    return run_node(SimulatorNode, args, name="simulator", spin=_run, shutdown_timeout=6.0, stream=sys.stdout)


if __name__ == "__main__":
    main()
