"""The controller node as a separate process.

1. The test process plays the robot in lockstep: every joint state it publishes must be answered by
   exactly one effort command with the same stamp, finite, within the torque limits and the rate
   limit, with the right status, through valid, malformed and hostile commands and joint states,
   a command timeout, a time reset and shutdown (zero torque).
2. The real simulator node (lockstep) plus the controller, under a hostile command stream: the
   controller stays alive, inside the torque limits, and the arm holds still.
"""

from __future__ import annotations

import collections
import math
import re
import sys
import time

import numpy as np
import pytest
import rclpy
from ament_index_python.packages import get_package_prefix
from conftest import REPO_ROOT, RclpyPeer
from geometry_msgs.msg import PoseStamped
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState

from regolith_contract import panda
from regolith_msgs.msg import Episode, JointEffortCommand, OscCommand, ToolGeometry
from regolith_osc_controller.config import ControllerConfig
from regolith_osc_controller.model import PandaModel

QOS = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
DT_NS = 4_000_000
RATE_STEP = panda.TAU_RATE_MAX * 0.004
YAML = REPO_ROOT / "regolith_osc_controller/config/controller.yaml"
TRACKING, HOLD_NO_COMMAND, HOLD_INVALID, HOLD_TIMEOUT = (
    JointEffortCommand.STATUS_TRACKING, JointEffortCommand.STATUS_HOLD_NO_COMMAND,
    JointEffortCommand.STATUS_HOLD_INVALID, JointEffortCommand.STATUS_HOLD_TIMEOUT)


def executable(package: str, name: str) -> str:
    return f"{get_package_prefix(package)}/lib/{package}/{name}"


def ns_to_stamp(msg_stamp, t_ns: int):
    msg_stamp.sec, msg_stamp.nanosec = divmod(t_ns, 1_000_000_000)
    return msg_stamp


def stamp_ns(stamp) -> int:
    return stamp.sec * 1_000_000_000 + stamp.nanosec


class RosPeer(RclpyPeer):
    """The controller's peers (simulator and policy) in one node of the test process."""

    def __init__(self, name: str):
        super().__init__(name)
        self.state_pub = self.node.create_publisher(JointState, "joint_states", QOS)
        self.command_pub = self.node.create_publisher(OscCommand, "osc_command", 10)
        self.efforts: list[JointEffortCommand] = []
        self.poses: dict[int, PoseStamped] = {}
        self.states: list[JointState] = []
        self.node.create_subscription(JointEffortCommand, "joint_effort_command", self.efforts.append, QOS)
        self.node.create_subscription(PoseStamped, "ee_pose",
                                      lambda m: self.poses.__setitem__(stamp_ns(m.header.stamp), m), QOS)

    def listen_to_states(self):
        self.node.create_subscription(JointState, "joint_states", self.states.append, QOS)

    def answer(self, t_ns: int) -> JointEffortCommand | None:
        for msg in reversed(self.efforts):
            if stamp_ns(msg.header.stamp) == t_ns:
                return msg
        return None



def joint_state(t_ns, q, qd=None, names=panda.JOINT_NAMES) -> JointState:
    msg = JointState()
    ns_to_stamp(msg.header.stamp, t_ns)
    msg.name = list(names)
    msg.position = [float(x) for x in q]
    msg.velocity = [float(x) for x in (np.zeros(len(q)) if qd is None else qd)]
    return msg


def command(t_ns, mode=OscCommand.MODE_ADAPTIVE, translation=(0.01, 0.0, 0.0), quat=(0.0, 0.0, 0.0, 1.0),
            kp=(100.0,) * 6, zeta=(1.0,) * 6, frame="panda_link0", action=()) -> OscCommand:
    msg = OscCommand()
    ns_to_stamp(msg.header.stamp, t_ns)
    msg.header.frame_id = frame
    msg.mode = mode
    tr, rot = msg.displacement.translation, msg.displacement.rotation
    tr.x, tr.y, tr.z = translation
    rot.x, rot.y, rot.z, rot.w = quat
    # rosidl's setters do not check fixed lengths; on the wire a fixed array always has its declared
    # length (a longer list is cut, a shorter one padded with whatever memory follows it), so wrong
    # lengths are tested in-process (test_node_checks_fixed_array_lengths).
    msg.stiffness = list(kp)
    msg.damping_ratio = list(zeta)
    msg.action = list(action)
    return msg


def assert_safe(msg: JointEffortCommand, previous: JointEffortCommand | None = None):
    assert list(msg.name) == list(panda.JOINT_NAMES)
    effort = np.array(msg.effort)
    assert effort.shape == (7,) and np.isfinite(effort).all()
    assert np.all(np.abs(effort) <= panda.TAU_MAX + 1e-9)
    if previous is not None:
        assert np.all(np.abs(effort - np.array(previous.effort)) <= RATE_STEP + 1e-9)


def test_core_constants_match_the_messages():
    from regolith_contract.actions import Mode
    from regolith_osc_controller.osc import Status

    assert [int(m) for m in Mode] == [OscCommand.MODE_IK, OscCommand.MODE_OSC_PART, OscCommand.MODE_ADAPTIVE]
    assert {s.name: int(s) for s in Status} == {
        "TRACKING": TRACKING, "HOLD_NO_COMMAND": HOLD_NO_COMMAND, "HOLD_INVALID": HOLD_INVALID,
        "HOLD_TIMEOUT": HOLD_TIMEOUT}


def start_controller(processes, ros_env, *params: str):
    args = [sys.executable, executable("regolith_osc_controller", "controller"), "--ros-args",
            "--params-file", str(YAML)]
    for p in params:
        args += ["-p", p]
    proc = processes.start(args, name="controller", env=ros_env)
    processes.wait_for_output(proc, "controller ready", timeout=30)
    return proc


def test_lockstep_answers_and_hostile_input(ros_env, processes):
    proc = start_controller(processes, ros_env, "command_timeout:=0.3", "use_sim_time:=true")
    plant = RosPeer("test_plant")
    model = PandaModel(ControllerConfig())
    q0 = panda.Q_DEFAULT.copy()
    t_ns = 10 * 1_000_000_000
    answers: list[JointEffortCommand] = []

    def step(msg: JointState, dt_ns=DT_NS) -> JointEffortCommand:
        nonlocal t_ns
        t_ns += dt_ns
        ns_to_stamp(msg.header.stamp, t_ns)
        plant.state_pub.publish(msg)
        assert plant.spin_until(lambda: plant.answer(t_ns) is not None, 5.0), \
            f"no answer to the joint state at {t_ns} ns\n{processes.output(proc)}"
        assert sum(stamp_ns(m.header.stamp) == t_ns for m in plant.efforts) == 1  # exactly one
        out = plant.answer(t_ns)
        assert_safe(out, answers[-1] if answers else None)
        answers.append(out)
        return out

    def send(msg: OscCommand, settle=0.05):
        plant.command_pub.publish(msg)
        plant.spin_for(settle)

    def expect(status: int, what: str, max_steps: int = 25) -> JointEffortCommand:
        """Step until an answer carries `status` (a command and the next state travel on different
        topics, so a loaded machine may deliver the state first)."""
        for _ in range(max_steps):
            out = step(joint_state(0, q0))
            if out.status == status:
                return out
        raise AssertionError(f"{what}: status {out.status}, expected {status}\n{processes.output(proc)}")

    try:
        # Discovery: repeat the first state until it is answered.
        first = joint_state(t_ns, q0)
        deadline = time.monotonic() + 20.0
        while plant.answer(t_ns) is None and time.monotonic() < deadline:
            plant.state_pub.publish(first)
            plant.spin_until(lambda: plant.answer(t_ns) is not None, 0.2)
        assert plant.answer(t_ns) is not None, processes.output(proc)
        answers.append(plant.answer(t_ns))
        assert_safe(answers[0])
        for _ in range(3):
            assert step(joint_state(0, q0)).status == HOLD_NO_COMMAND

        # ee_pose is the TCP from FK, in the base frame; joints are matched by name, extras ignored.
        q1 = q0 + np.array([0.1, -0.05, 0.2, 0.1, -0.3, 0.05, 0.4])
        names = list(reversed(panda.JOINT_NAMES)) + ["panda_finger_joint1"]
        step(joint_state(0, list(q1[::-1]) + [0.04], names=names))
        assert plant.spin_until(lambda: t_ns in plant.poses, 2.0)
        pose = plant.poses[t_ns]
        assert pose.header.frame_id == "panda_link0"
        p, R = model.tcp_pose(q1)
        got = pose.pose.position
        np.testing.assert_allclose([got.x, got.y, got.z], p, atol=1e-9)
        for _ in range(3):
            step(joint_state(0, q0))

        # A valid command is tracked.
        send(command(t_ns))
        out = expect(TRACKING, "valid command")
        assert np.abs(out.effort).max() > 0.1  # it pulls toward the displaced target

        # Malformed and hostile commands: each is rejected, the node holds with safe gains.
        hostile = {
            "nan translation": lambda t: command(t, translation=(math.nan, 0.0, 0.0)),
            "inf stiffness": lambda t: command(t, kp=(math.inf,) * 6),
            "stiffness too high": lambda t: command(t, kp=(1e5,) * 6),
            "negative damping": lambda t: command(t, zeta=(-1.0,) * 6),
            "nan damping": lambda t: command(t, zeta=(math.nan,) * 6),
            "unknown mode": lambda t: command(t, mode=9),
            "other mode": lambda t: command(t, mode=OscCommand.MODE_IK),
            "stale stamp": lambda t: command(t - 400_000_000),
            "future stamp": lambda t: command(t + 10_000_000_000),
            "zero quaternion": lambda t: command(t, quat=(0.0, 0.0, 0.0, 0.0)),
            "non-unit quaternion": lambda t: command(t, quat=(0.0, 0.0, 0.5, 0.5)),
            "5 m away": lambda t: command(t, translation=(5.0, 0.0, 0.0)),
            "other frame": lambda t: command(t, frame="world"),
            "5-value action": lambda t: command(t, action=(0.0,) * 5),
            "huge numbers": lambda t: command(t, translation=(1e308, -1e308, 1e308), kp=(1e308,) * 6),
        }
        for name, make in hostile.items():
            send(make(t_ns))
            expect(HOLD_INVALID, name)
        assert proc.poll() is None
        accepted = t_ns
        send(command(t_ns))
        expect(TRACKING, "valid command after hostile ones")
        send(command(accepted))  # the same stamp again: out of order
        expect(HOLD_INVALID, "repeated stamp")

        # Unusable joint states are still answered (stamp matched), with a safe torque.
        garbage = [
            joint_state(0, q0[:3], names=panda.JOINT_NAMES[:3]),
            joint_state(0, np.full(7, math.nan)),
            joint_state(0, q0, qd=np.full(7, math.inf)),
            joint_state(0, q0, qd=np.zeros(0)),
            joint_state(0, list(q0) + [0.0], names=list(panda.JOINT_NAMES) + ["panda_joint1"]),
            joint_state(0, q0, names=[f"fer_joint{i}" for i in range(1, 8)]),
        ]
        for msg in garbage:
            step(msg)
        step(joint_state(0, q0))

        # Commands stop: after command_timeout (sim time) it holds position with damping.
        for _ in range(4):
            out = step(joint_state(0, q0), dt_ns=100_000_000)
        assert out.status == HOLD_TIMEOUT

        # Time going back (a new episode) resets the controller to holding the new pose.
        t_ns = 0
        out = step(joint_state(0, q0))
        assert out.status == HOLD_NO_COMMAND
        send(command(t_ns))
        expect(TRACKING, "valid command after the reset")
        assert proc.poll() is None

        # Shutdown: a final zero torque.
        n_before = len(plant.efforts)
        processes_stop = processes.stop(proc)
        plant.spin_until(lambda: len(plant.efforts) > n_before, 3.0)
        assert processes_stop == 0
        assert len(plant.efforts) == n_before + 1
        assert list(plant.efforts[-1].effort) == [0.0] * 7
        output = processes.output(proc)
        assert "rejected command #1" in output
        summary = re.search(r"controller stopped .*: (\d+) joint states \((\d+) unusable\), (\d+) commands "
                            r"accepted, (\d+) rejected", output)
        assert summary, output
        assert int(summary.group(2)) == len(garbage)
        assert int(summary.group(3)) == 3 and int(summary.group(4)) == len(hostile) + 1
        assert "time went back" in output
    finally:
        plant.close()


def test_command_lockstep_asks_again_for_a_command_lost_at_start_up(ros_env, processes):
    """A policy whose ee_pose reader was matched only after the first pose went out (DDS drops a message
    for a reader it has not matched yet) still gets that pose, re-sent while the state waits; its
    command releases the state, and the same command sent again is ignored, not re-applied."""
    proc = start_controller(processes, ros_env, "command_lockstep:=true", "command_wait_timeout:=30.0",
                            "command_resend_period:=0.3", "use_sim_time:=true")
    plant = RosPeer("test_plant")
    late = None
    try:
        q0 = np.asarray(panda.Q_DEFAULT, dtype=float)
        assert plant.spin_until(lambda: plant.node.count_subscribers("joint_states") > 0, 10.0)
        plant.state_pub.publish(joint_state(0, q0))  # a control tick: it waits for its command
        assert plant.spin_until(lambda: 0 in plant.poses, 10.0)
        plant.spin_for(0.5)
        assert plant.answer(0) is None  # still waiting

        late = RosPeer("test_late_policy")  # its ee_pose reader did not exist when the pose went out
        assert late.spin_until(lambda: 0 in late.poses, 10.0), "the waiting state's ee_pose was not re-sent"
        got, first = late.poses[0].pose.position, plant.poses[0].pose.position
        assert (got.x, got.y, got.z) == (first.x, first.y, first.z)
        assert late.spin_until(lambda: late.node.count_subscribers("osc_command") > 0, 10.0)
        late.command_pub.publish(command(0))
        assert plant.spin_until(lambda: plant.answer(0) is not None, 10.0)
        assert plant.answer(0).status == TRACKING

        late.command_pub.publish(command(0, translation=(0.0, 0.05, 0.0)))  # a repeat (content aside)
        late.spin_for(0.3)
        plant.state_pub.publish(joint_state(DT_NS, q0))
        assert plant.spin_until(lambda: plant.answer(DT_NS) is not None, 10.0)
        assert plant.answer(DT_NS).status == TRACKING  # not HOLD_INVALID for a repeated stamp
        processes.stop(proc)
        output = processes.output(proc)
        assert "1 duplicate commands ignored" in output, output[-2000:]
        assert "0 commands missed in lockstep" in output
    finally:
        plant.close()
        if late is not None:
            late.close()


def tool_geometry(t_ns: int, name: str) -> ToolGeometry:
    msg = ToolGeometry()
    ns_to_stamp(msg.header.stamp, t_ns)
    msg.header.frame_id = "panda_link8"
    msg.name = name
    msg.mass = 0.4
    msg.center_of_mass.z = 0.05
    msg.tool_center_point.z = 0.12
    msg.inertia = [1e-3, 0.0, 0.0, 0.0, 1e-3, 0.0, 0.0, 0.0, 1e-3]
    return msg


@pytest.mark.parametrize("announced", [False, True], ids=["tool", "episode"])
def test_a_new_episode_ends_the_previous_one(ros_env, processes, announced):
    """A reset in lockstep: the next episode (its /episode, or where none comes its tool) can reach the
    controller while the previous episode's state still waits for its command, and that command can
    come after it. The state is answered when the episode starts, the late command is dropped, and
    the new episode's first answer is the one a fresh controller gives (a late command used to prime
    the new controller with the old state and target)."""
    proc = start_controller(processes, ros_env, "command_lockstep:=true", "command_wait_timeout:=30.0",
                            "use_sim_time:=true")
    plant = RosPeer("test_plant")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    tools = plant.node.create_publisher(ToolGeometry, "tool/geometry", latched)
    episodes = plant.node.create_publisher(Episode, "episode", latched)
    period = 20_000_000  # the command period (50 Hz): episodes start on control ticks
    try:
        q_old = np.asarray(panda.Q_DEFAULT, dtype=float)
        q_new = q_old + np.array([0.2, -0.15, 0.1, 0.2, -0.1, 0.15, 0.3])
        assert plant.spin_until(lambda: plant.node.count_subscribers("joint_states") > 0
                                and plant.node.count_subscribers("osc_command") > 0
                                and plant.node.count_subscribers("tool/geometry") > 0
                                and plant.node.count_subscribers("episode") > 0, 10.0)

        def mount(t_ns: int, name: str, count: int):
            if announced:  # as the simulator does: the episode, then its tool
                episode = Episode(episode_id=count, tool=name)
                ns_to_stamp(episode.header.stamp, t_ns)
                episodes.publish(episode)
            tools.publish(tool_geometry(t_ns, name))
            assert plant.spin_until(lambda: processes.output(proc).count("mounted") >= count and (
                not announced or processes.output(proc).count(": a fresh controller") >= count), 10.0)

        def first_step(t_ns: int, q) -> JointEffortCommand:
            plant.state_pub.publish(joint_state(t_ns, q))
            assert plant.spin_until(lambda: t_ns in plant.poses, 10.0)
            plant.command_pub.publish(command(t_ns, translation=(0.02, -0.01, 0.015)))
            assert plant.spin_until(lambda: plant.answer(t_ns) is not None, 10.0)
            return plant.answer(t_ns)

        mount(0, "first", 1)
        plant.state_pub.publish(joint_state(0, q_old))  # the old episode's state waits for its command
        assert plant.spin_until(lambda: 0 in plant.poses, 10.0)
        plant.spin_for(0.2)
        assert plant.answer(0) is None
        mount(period, "second", 2)  # the reset comes first: the waiting state is answered
        assert plant.spin_until(lambda: plant.answer(0) is not None, 10.0)
        assert plant.answer(0).status == HOLD_TIMEOUT
        # the old episode's command, late (a large one: had it primed the new controller, the rate
        # limiter would carry its torque into the new episode's first answer)
        plant.command_pub.publish(command(0, translation=(0.1, -0.1, 0.1), kp=(250.0,) * 6))
        plant.spin_for(0.3)
        after_reset = first_step(period, q_new)

        mount(2 * period, "third", 3)  # the same first step on a controller nothing reached before
        fresh = first_step(2 * period, q_new)
        assert after_reset.status == fresh.status == TRACKING
        np.testing.assert_allclose(after_reset.effort, fresh.effort, rtol=0, atol=1e-9)
        if announced:  # garbage announcements change nothing: had the first been taken, every
            # command until t=1000 s would be dropped as stale and the arm held
            for count, (sec, nanosec) in enumerate(((1000, 0), (0, 1_500_000_000)), 1):
                garbage = Episode(episode_id=99, tool="third")
                garbage.header.stamp.sec, garbage.header.stamp.nanosec = sec, nanosec
                episodes.publish(garbage)  # (one at a time: the reader keeps the last only)
                assert plant.spin_until(lambda: f"episode 99 rejected (#{count})" in processes.output(proc), 10.0), \
                    processes.output(proc)[-2000:]
            t = 3 * period
            plant.state_pub.publish(joint_state(t, q_new))
            assert plant.spin_until(lambda: t in plant.poses, 10.0)
            plant.command_pub.publish(command(t, translation=(0.02, -0.01, 0.015)))
            assert plant.spin_until(lambda: plant.answer(t) is not None, 10.0)
            assert plant.answer(t).status == TRACKING
        processes.stop(proc)
        out = processes.output(proc)
        assert "1 stale dropped" in out, out[-2000:]
        assert out.count(": a fresh controller") == (3 if announced else 0), out[-2000:]  # (the garbage started none)
    finally:
        plant.close()


def test_hostile_stream_against_the_simulator(ros_env, processes):
    sim = processes.start([sys.executable, executable("regolith_sim", "simulator"), "--ros-args",
                           "-p", "mode:=lockstep", "-p", "particles:=200", "-p", "terrain:=flat",
                           "-p", "tool:=specialist", "-p", "wait_for_subscribers:=2"], name="simulator", env=ros_env)
    ctl = start_controller(processes, ros_env, "use_sim_time:=true")
    test = RosPeer("test_attacker")
    test.listen_to_states()
    rng = np.random.default_rng(7)
    try:
        assert test.spin_until(lambda: len(test.states) > 10 and len(test.efforts) > 10
                               and len(test.poses) > 10, 90.0), \
            processes.dump()
        start_pose = test.poses[max(test.poses)].pose.position
        nasty = [math.nan, math.inf, -math.inf, 1e300, -5.0, 1e4]
        deadline = time.monotonic() + 20.0
        sent = 0
        # At least 400 hostile commands over at least 2 s of wall time and 200 efforts answered
        # meanwhile (a loaded machine steps slower: send for longer, up to the deadline), and until
        # the controller has been seen rejecting (not just waiting for a first command).
        started, efforts_before = time.monotonic(), len(test.efforts)
        while time.monotonic() < deadline and not (
                sent >= 400 and time.monotonic() - started > 2.0 and len(test.efforts) - efforts_before > 200
                and any(m.status == HOLD_INVALID for m in test.efforts[-50:])):
            t = stamp_ns(test.states[-1].header.stamp)
            kind = sent % 8
            kp, zeta = list(rng.uniform(10, 250, 6)), list(rng.uniform(0.5, 2.5, 6))
            translation, quat = list(rng.uniform(-0.05, 0.05, 3)), [0.0, 0.0, 0.0, 1.0]
            mode = OscCommand.MODE_ADAPTIVE
            if kind == 0:
                kp[rng.integers(6)] = float(rng.choice(nasty))
            elif kind == 1:
                zeta[rng.integers(6)] = float(rng.choice(nasty))
            elif kind == 2:
                translation[rng.integers(3)] = float(rng.choice(nasty))
            elif kind == 3:
                quat = list(rng.normal(size=4) * 3)
            elif kind == 4:
                mode = int(rng.integers(3, 256))
            elif kind == 5:
                t = int(t - rng.integers(1, 5) * 1_000_000_000)  # stale
                if t < 0:  # (too early for a stale stamp: out-of-range gains instead)
                    kp = [1e6] * 6
            elif kind == 6:
                kp = [float(rng.uniform(250.5, 1e6))] * 6
            else:
                translation = [float(rng.uniform(1, 100))] * 3
            test.command_pub.publish(command(max(t, 0), mode=mode, translation=translation, quat=quat,
                                             kp=kp, zeta=zeta))
            sent += 1
            test.spin_for(0.004)
        test.spin_for(0.2)
        assert ctl.poll() is None and sim.poll() is None, processes.dump()
        efforts = list(test.efforts)
        assert sent >= 400 and len(efforts) > 200, (sent, len(efforts))
        for msg in efforts:
            assert_safe(msg)
        statuses = collections.Counter(int(m.status) for m in efforts)
        assert statuses[TRACKING] == 0 and statuses[HOLD_INVALID] > 0, statuses
        assert efforts[-1].status == HOLD_INVALID
        end = test.poses[max(test.poses)].pose.position
        drift = np.linalg.norm([end.x - start_pose.x, end.y - start_pose.y, end.z - start_pose.z])
        assert drift < 2e-3, drift
        # and at rest: the hold damps out what moves it (the settling from the random start pose, a
        # gravity re-sample), so the arm must come to rest soon, not at a fixed instant
        def speed():
            return float(np.abs(np.array(test.states[-1].velocity)).max())
        assert test.spin_until(lambda: speed() < 0.01, 10.0), speed()
        sim_time = stamp_ns(test.states[-1].header.stamp) * 1e-9
        assert sim_time > 0.5
        print(f"hostile stream: {sent} commands, {len(efforts)} efforts, {sim_time:.2f} s sim time, "
              f"drift {drift * 1e3:.3f} mm")
    finally:
        test.close()
    assert processes.stop(ctl) == 0
    out = processes.output(ctl)
    assert "rejected command #1" in out and "numerical faults" in out
    assert re.search(r"(\d+) rejected", out.split("controller stopped")[-1]).group(1) != "0"


def test_simulator_waits_for_the_recorder_on_the_other_nodes_topics(ros_env, processes):
    """With wait_for_recorder the first step waits until the recorder listens to /clock and to the
    controller's efforts, not only to the simulator's own topics: a recorder slow to discover the
    controller would otherwise miss the first efforts (a CI bag lost 0.75 s of them)."""
    from geometry_msgs.msg import WrenchStamped
    from rosgraph_msgs.msg import Clock
    from sensor_msgs.msg import PointCloud2

    from regolith_msgs.msg import ExcavationMetrics, RewardTerms

    sim = processes.start([sys.executable, executable("regolith_sim", "simulator"), "--ros-args",
                           "-p", "mode:=lockstep", "-p", "particles:=200", "-p", "terrain:=flat",
                           "-p", "tool:=specialist", "-p", "wait_for_subscribers:=2",
                           "-p", "wait_for_recorder:=true", "-p", "recorder_node:=late_recorder"],
                          name="simulator", env=ros_env)
    ctl = start_controller(processes, ros_env, "use_sim_time:=true")
    test = RosPeer("test_half_recorder")  # listens to every topic of the simulator's own
    test.listen_to_states()
    for msg_type, topic in [(Clock, "/clock"), (WrenchStamped, "tool/wrench"),
                            (JointState, "external_joint_torques"), (RewardTerms, "reward_terms"),
                            (ExcavationMetrics, "regolith/metrics"), (PointCloud2, "regolith/points")]:
        test.node.create_subscription(msg_type, topic, lambda m: None, QOS)
    recorder = None
    try:
        processes.wait_for_output(sim, "simulating at", timeout=90)  # its start-up wait has begun
        test.spin_for(4.0)
        assert not test.states, "stepped before the recorder listened to /clock and the efforts"
        # Like the real recorder: a node of its own that subscribes to a topic once it has discovered
        # its writer, with a queue deep enough to keep everything until it is read.
        context = Context()
        rclpy.init(context=context)
        recorder = rclpy.create_node("late_recorder", context=context)
        spin = SingleThreadedExecutor(context=context)
        spin.add_node(recorder)
        recorder.create_subscription(Clock, "/clock", lambda m: None, QOS)
        deadline = time.monotonic() + 30.0
        while not recorder.get_publishers_info_by_topic("joint_effort_command") and time.monotonic() < deadline:
            spin.spin_once(timeout_sec=0.05)
        deep = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
        recorded: list[JointEffortCommand] = []
        recorder.create_subscription(JointEffortCommand, "joint_effort_command", recorded.append, deep)
        deadline = time.monotonic() + 60.0
        while len(test.states) <= 10 and time.monotonic() < deadline:
            test.spin_for(0.02)
            spin.spin_once(timeout_sec=0.02)
        assert len(test.states) > 10, processes.dump()
        for _ in range(25):
            spin.spin_once(timeout_sec=0.02)
        assert recorded and stamp_ns(recorded[0].header.stamp) == 0, [stamp_ns(m.header.stamp) for m in recorded[:3]]
    finally:
        test.close()
        if recorder is not None:
            spin.shutdown(timeout_sec=1.0)
            recorder.destroy_node()
            rclpy.try_shutdown(context=context)
    assert sim.poll() is None and ctl.poll() is None, processes.dump()


def test_node_checks_fixed_array_lengths(ros_env):
    """In-process (no wire, where lengths are forced): wrong fixed-array lengths and garbage joint
    states reach the node's callbacks and are rejected / answered safely."""
    from regolith_osc_controller.nodes.controller import ControllerNode

    context = Context()
    rclpy.init(context=context)
    try:
        node = ControllerNode(context=context)
        published: list[JointEffortCommand] = []
        node.effort_pub.publish = published.append
        node._on_joint_state(joint_state(1_000_000_000, panda.Q_DEFAULT))
        assert published[-1].status == HOLD_NO_COMMAND
        for bad in (command(1_000_000_000, kp=(100.0,) * 5), command(1_000_000_000, zeta=(1.0,) * 7)):
            assert len(bad.stiffness) != 6 or len(bad.damping_ratio) != 6
            node._on_command(bad)
        assert node.session.rejected_commands == 2 and node.controller.rejections["length"] == 2
        node._on_command(command(1_000_000_000))
        assert node.session.accepted_commands == 1
        for t, msg in enumerate([joint_state(0, [0.0] * 3, names=panda.JOINT_NAMES[:3]),
                                 joint_state(0, [math.nan] * 7), JointState()], start=2):
            ns_to_stamp(msg.header.stamp, t * 1_000_000_000)
            node._on_joint_state(msg)
            assert stamp_ns(published[-1].header.stamp) == t * 1_000_000_000
            assert_safe(published[-1], published[-2])
        assert node.session.bad_states == 3
        for level in ("info", "warn", "error", "info"):  # rclpy refuses a call site whose severity changes
            node._log(level, f"a {level} message", key=None if level == "error" else "throttled")
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)
