"""The node graph over real topics between real processes: lockstep determinism, recording without
loss, exact replay into a fresh controller, an independent bag reader, the hardware-swap stand-in,
clean shutdown, and a node killed mid-run not taking the others down."""

from __future__ import annotations

import importlib
import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import conftest
import numpy as np
import pytest
from rclpy.serialization import deserialize_message

from regolith_bringup.bag import BagReader

REPO = Path(__file__).resolve().parents[1]
GRAPH = REPO / "ros2_ws/src/regolith_bringup/config/graph.yaml"
SMALL = ["--set", "simulator.particles=300", "--set", "simulator.iterations=2",
         "--set", "simulator.episode_duration=1.0",
         "--set", "simulator.pointcloud_rate=5.0", "--set", "depth_camera.enabled=false",
         "--set", "simulator.tool=specialist", "--set", "simulator.episode_start_delay=0.5"]


@pytest.fixture(scope="module")
def shared_cache(tmp_path_factory):
    """One pile/SDF cache for the module's graphs (settling once, not per test)."""
    return str(tmp_path_factory.mktemp("regolith_cache"))


def run_graph(ros_env, cache, bag: Path, *extra, timeout=240) -> subprocess.CompletedProcess:
    env = dict(ros_env, REGOLITH_CACHE=cache)
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(GRAPH), *SMALL, "--set", f"recorder.output={bag}", *extra]
    result = conftest.run_tree(cmd, env, timeout)  # (past the timeout, the graph's nodes killed too)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-2000:]
    return result


def message_class(type_name: str):
    package, _, name = type_name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), name)


def read(bag: Path, topics) -> dict[str, list]:
    out = {t: [] for t in topics}
    classes = {}
    for m in BagReader(bag).messages(topics=list(topics)):
        cls = classes.setdefault(m.type, message_class(m.type))
        out[m.topic].append(deserialize_message(m.data, cls))
    return out


def stamp(msg) -> int:
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


# the default graph as it is, depth camera included (a short episode, few particles: SMALL)
WITH_CAMERA = ("--set", "depth_camera.enabled=true")
# topics stamped by the wall clock, whose payloads no two runs share
WALL_CLOCK_TOPICS = ("/rosout", "/parameter_events")


@pytest.fixture(scope="module")
def recorded_run(tmp_path_factory, shared_cache):
    """One small recorded lockstep run shared by the read-only checks below."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(next(conftest._domain_ids)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bag = tmp_path_factory.mktemp("run") / "bag"
    result = run_graph(env, shared_cache, bag, *WITH_CAMERA)
    return bag, result.stdout


def test_lockstep_answers_every_state_and_loses_no_message(recorded_run):
    bag, log = recorded_run
    data = read(bag, ["/joint_states", "/joint_effort_command", "/clock", "/osc_command", "/reward_terms"])
    states, efforts = data["/joint_states"], data["/joint_effort_command"]
    steps = 250  # 1 s at 250 Hz
    assert "stopped after 250 steps" in log
    assert "0 missed and 0 rejected" in log, log[-3000:]
    # every physics step's state (plus the final one) is in the bag, and every one was answered
    assert len(states) == steps + 1 and len(data["/clock"]) == steps + 1
    assert sorted(stamp(m) for m in efforts)[:steps] == sorted(stamp(m) for m in states)[:steps]
    # a command at every 50 Hz tick (t = 0 .. 1 s: 51), a reward for every completed control step
    # (a command the controller asked for again, after 1 s without it, may be in the bag twice: the same)
    by_stamp = {}
    for m in data["/osc_command"]:
        assert list(by_stamp.setdefault(stamp(m), m).action) == list(m.action)
    assert len(by_stamp) == 51 and len(data["/reward_terms"]) == 50
    # a recorder that lost messages would show gaps in the 4 ms state stamps
    diffs = np.diff(sorted(stamp(m) for m in states))
    assert np.all(diffs == 4_000_000)


def test_external_joint_torques_come_with_every_joint_state(recorded_run):
    """The hardware-like estimate of the regolith's load is recorded: one per joint state, same
    stamp and joint names, zero exactly while the tool feels no wrench (this short run's tool does
    not reach the pile: the values are test_osc's and test_task's)."""
    bag, _ = recorded_run
    data = read(bag, ["/joint_states", "/external_joint_torques", "/tool/wrench"])
    states = {stamp(m): m for m in data["/joint_states"]}
    external = {stamp(m): m for m in data["/external_joint_torques"]}
    assert external.keys() == states.keys()
    for t, m in external.items():
        assert list(m.name) == list(states[t].name) and len(m.effort) == 7 and not m.position
        assert np.all(np.isfinite(m.effort))
    wrenches = {stamp(m): m.wrench for m in data["/tool/wrench"]}
    assert len(wrenches.keys() & external.keys()) >= 250
    for t in wrenches.keys() & external.keys():
        w = wrenches[t]
        loaded = any(v != 0.0 for v in (w.force.x, w.force.y, w.force.z, w.torque.x, w.torque.y, w.torque.z))
        assert loaded == any(v != 0.0 for v in external[t].effort), t


def test_bag_is_readable_by_an_independent_reader(recorded_run):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    bag, _ = recorded_run
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with AnyReader([bag], default_typestore=typestore) as reader:
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics["/joint_states"] == "sensor_msgs/msg/JointState"
        assert topics["/osc_command"] == "regolith_msgs/msg/OscCommand"
        counts = {}
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)  # custom types from the bag's own schemas
            counts[connection.topic] = counts.get(connection.topic, 0) + 1
            if connection.topic == "/osc_command":
                assert len(msg.stiffness) == 6 and len(msg.action) == 18
    ours = {}
    for m in BagReader(bag).messages():
        ours[m.topic] = ours.get(m.topic, 0) + 1
    assert counts == ours


def test_metrics_recomputed_from_the_bag_equal_the_live_ones(tmp_path, shared_cache):
    """Two 2.5 s episodes (the scripted tool reaches the pile), a cloud at every control tick: the
    joint states and clouds, fed to the task's own accumulator, give the metrics the simulator
    published, exactly (the same float32 particles, the same float64 joint velocities). The first
    episode's jerk is NaN: its last state is not published (the next episode's first comes instead)."""
    from regolith_bringup.metrics import live, read_episodes, recompute

    env = dict(os.environ, ROS_DOMAIN_ID=str(next(conftest._domain_ids)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bag = tmp_path / "bag"
    run_graph(env, shared_cache, bag, "--set", "simulator.episode_duration=2.5", "--set", "simulator.episodes=2",
              "--set", "simulator.pointcloud_rate=50.0")
    episodes = read_episodes(bag)
    assert len(episodes) == 2
    first, last = (recompute(ep) for ep in episodes)
    published = [live(ep) for ep in episodes]
    assert published[1]["dust"] > 0.0 and published[1]["dust_paper"] > 0.0  # the tool stirred the pile
    for key in ("episode_id", "particles_lifted", "particles_stabilized", "excavated_volume", "excavated_volume_hard",
                "dust", "dust_paper", "jerk_mean_squared"):
        assert last[key] == published[1][key], key
        if key != "jerk_mean_squared":
            assert first[key] == published[0][key], key
    assert np.isnan(first["jerk_mean_squared"]) and published[0]["jerk_mean_squared"] > 0.0
    # with only the clouds the simulator always sends (start, cache refreshes, end): dust_paper unknown
    ep = episodes[1]
    kept = {ep["start_ns"] + dt for dt in (0, 20_000_000, 2_020_000_000)} | {max(ep["clouds"])}  # end
    partial = recompute(dict(ep, clouds={t: c for t, c in ep["clouds"].items() if t in kept}))
    assert np.isnan(partial["dust_paper"]) and partial["dust"] == published[1]["dust"]
    assert partial["excavated_volume"] == published[1]["excavated_volume"]


def payloads(bag: Path) -> dict[str, list[bytes]]:
    """Each topic's distinct serialized messages in the order they were first recorded (a message
    sent again, e.g. an ee_pose the controller repeats while it waits, counts once)."""
    out: dict[str, dict[bytes, None]] = {}
    for m in BagReader(bag).messages():
        if m.topic not in WALL_CLOCK_TOPICS:
            out.setdefault(m.topic, {}).setdefault(m.data)
    return {topic: list(seen) for topic, seen in out.items()}


class Watcher(threading.Thread):
    """Foxglove clients of a graph's bridge (test_foxglove_bridge's): one that subscribes to every
    channel as it is advertised and reads all, and one that subscribes to everything and never reads."""

    def __init__(self, port: int):
        super().__init__(daemon=True)
        self.port, self.done, self.client, self.error = port, threading.Event(), None, None

    def run(self) -> None:
        from test_foxglove_bridge import SUBPROTOCOL, Client, stalled_client
        from websockets.exceptions import ConnectionClosed
        from websockets.sync.client import connect
        try:
            while not self.done.is_set():  # until the bridge is up
                try:
                    ws = connect(f"ws://127.0.0.1:{self.port}", subprotocols=[SUBPROTOCOL], max_size=None)
                    break
                except OSError:
                    time.sleep(0.2)
            else:
                return
            stalled = None
            try:
                with ws:
                    self.client = Client(ws)
                    while not self.done.is_set():
                        self.client.pump(timeout=0.2)
                        new = [t for t in self.client.channels if t not in self.client.subscriptions.values()]
                        if new:
                            self.client.subscribe(*new)
                        if stalled is None and "/joint_states" in self.client.channels:
                            stalled = stalled_client(self.port, [c["id"] for c in self.client.channels.values()])
            finally:
                if stalled is not None:
                    stalled.close()
        except ConnectionClosed:  # the graph ended: the bridge closes its clients
            pass
        except Exception as err:  # noqa: BLE001 (reported by the test)
            self.error = err


def test_two_lockstep_runs_record_byte_identical_payloads(recorded_run, tmp_path, shared_cache):
    """The default graph in lockstep is bit-reproducible: every topic but the wall-clock ones, depth
    images included (a frame waits for its own cloud), the same bytes in the same order. The second
    run serves itself live to Foxglove (graph.foxglove) with a reading and a never-reading client: what
    the reader gets is the graph's own messages, and the bag is the same as without the bridge."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(next(conftest._domain_ids)), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    bag_a, _ = recorded_run
    bag_b = tmp_path / "bag"
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    watcher = Watcher(port)
    watcher.start()
    try:
        run_graph(env, shared_cache, bag_b, *WITH_CAMERA, "--set", "graph.foxglove=true",
                  "--set", f"foxglove_bridge.port={port}")
    finally:
        watcher.done.set()
        watcher.join(timeout=10)
    a, b = payloads(bag_a), payloads(bag_b)
    assert a.keys() == b.keys() and {"/camera_front/depth/image_raw", "/regolith/points"} <= a.keys()
    assert len(a["/camera_front/depth/image_raw"]) == 6  # a frame every 0.2 s of the 1 s episode
    differing = {t: sum(x != y for x, y in zip(a[t], b[t])) + abs(len(a[t]) - len(b[t])) for t in a if a[t] != b[t]}
    assert not differing, f"messages that differ between the runs, per topic: {differing}"

    assert watcher.error is None and watcher.client is not None, watcher.error
    seen = watcher.client.messages
    shown = {"/joint_states", "/tool/wrench", "/camera_front/depth/image_raw", "/camera_side/depth/image_raw",
             "/regolith/points", "/regolith/metrics", "/reward_terms", "/frames", "/robot_description",
             "/scene/tool", "/scene/terrain"}
    assert shown <= {t for t, m in seen.items() if m}, sorted((t, len(m)) for t, m in seen.items())
    # the graph's own bytes: every joint state the reader got is one the bag has
    recorded = set(b["/joint_states"])
    assert len(seen["/joint_states"]) > 50 and set(seen["/joint_states"]) <= recorded
    # docs/foxglove_layout.json shows only topics the live graph serves
    assert layout_topics() <= {t for t, m in seen.items() if m}, layout_topics() - set(seen)


def layout_topics() -> set[str]:
    """Every topic docs/foxglove_layout.json names (3D topics and layers, images, plots, raw messages)."""
    import json
    import re
    found = set()

    def walk(x):
        if isinstance(x, dict):
            for key, value in x.items():
                if key in ("topic", "imageTopic", "calibrationTopic") and isinstance(value, str):
                    found.add(value)
                elif key in ("topicPath", "value") and isinstance(value, str):
                    found.add(re.match(r"(/[\w/]+?)(\.|\[|$)", value).group(1))
                elif key == "topics" and isinstance(value, dict):
                    found.update(value)
                walk(value)
        elif isinstance(x, list):
            for item in x:
                walk(item)
    walk(json.loads((REPO / "docs/foxglove_layout.json").read_text()))
    return found


def test_the_foxglove_layout_is_the_scripts_and_names_the_graphs_topics():
    result = subprocess.run([sys.executable, str(REPO / "scripts/foxglove_layout.py"), "--check"],
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr
    topics = layout_topics()
    assert {"/robot_description", "/scene/tool", "/scene/terrain", "/regolith/points", "/joint_states",
            "/camera_front/depth/image_raw", "/camera_side/depth/image_raw", "/regolith/metrics"} <= topics


def test_replay_into_a_fresh_controller_reproduces_the_efforts(recorded_run, tmp_path, ros_env, processes):
    """Play the recorded joint states, gain commands and tool geometry into a fresh controller and
    record what it answers: the same efforts to 1e-9."""
    bag, _ = recorded_run
    replay_bag = tmp_path / "replay"
    controller = processes.start(["ros2", "run", "regolith_osc_controller", "controller", "--ros-args",
                                  "-p", "use_sim_time:=false", "-p", "command_lockstep:=true",
                                  "-p", "command_wait_timeout:=5.0"], name="controller")
    recorder = processes.start(["ros2", "bag", "record", "-o", str(replay_bag), "/joint_effort_command"],
                               name="recorder")
    time.sleep(2.0)
    play = subprocess.run(["ros2", "bag", "play", str(bag), "--topics", "/tool/geometry", "/joint_states",
                           "/osc_command", "--wait-for-subscriptions", "10"],
                          env=ros_env, capture_output=True, text=True, timeout=120)
    assert play.returncode == 0, play.stdout + play.stderr
    time.sleep(1.5)
    processes.stop(recorder)
    processes.stop(controller)
    recorded = {stamp(m): m for m in read(bag, ["/joint_effort_command"])["/joint_effort_command"]}
    replayed = {stamp(m): m for m in read(replay_bag, ["/joint_effort_command"])["/joint_effort_command"]}
    # every effort the simulator stepped with (the final state, after the episode's last step, is
    # answered during shutdown and drives nothing); the player's states reached the controller over
    # DDS, which lost 2 of 251 in one CI run (the efforts after them still matched): allow that much
    stepped = sorted(recorded)[:250]
    common = [t for t in stepped if t in replayed]
    missing = [t * 1e-9 for t in stepped if t not in replayed]
    assert len(missing) <= 2, f"{len(missing)} states not answered in the replay: {missing[:10]}"
    errors = {t: float(np.max(np.abs(np.subtract(recorded[t].effort, replayed[t].effort)))) for t in common}
    bad = {t * 1e-9: e for t, e in errors.items() if e > 1e-9}
    assert not bad, f"{len(bad)} efforts differ: {dict(list(bad.items())[:6])}"


STAND_IN = textwrap.dedent("""
    # A stand-in for the real arm: only hardware topics (joint_states from a bare MuJoCo Panda, wall
    # clock stamps, effort commands consumed), no /clock and nothing simulation-only.
    import sys, time, threading, numpy as np, rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from regolith_msgs.msg import JointEffortCommand
    from regolith_contract import panda
    from regolith_sim.arm import ArmPhysics
    rclpy.init(); node = rclpy.create_node("fake_arm")
    qos = QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE)
    pub = node.create_publisher(JointState, "joint_states", qos)
    arm = ArmPhysics(); latest = {"tau": np.zeros(7), "n": 0}
    def on_effort(m):
        latest["tau"] = np.asarray(m.effort); latest["n"] += 1
    node.create_subscription(JointEffortCommand, "joint_effort_command", on_effort, qos)
    def spin():
        try:
            rclpy.spin(node)
        except Exception:  # the shutdown below ends the spin (ExternalShutdownException)
            pass
    spinner = threading.Thread(target=spin, daemon=True); spinner.start()
    for k in range(int(sys.argv[1])):
        msg = JointState(); msg.header.stamp = node.get_clock().now().to_msg()
        msg.name = list(panda.JOINT_NAMES); msg.position = arm.q.tolist(); msg.velocity = arm.qd.tolist()
        msg.effort = arm.tau_measured.tolist(); pub.publish(msg)
        time.sleep(0.004); arm.step(latest["tau"])
    print("efforts received", latest["n"], "moved", float(np.abs(arm.q - panda.Q_DEFAULT).max()), flush=True)
    # end the spinning thread before the interpreter does: a C++ executor thread torn down while
    # running aborted the process once ("terminate called without an active exception")
    rclpy.try_shutdown(); spinner.join(timeout=10.0)
""")


def test_controller_and_policy_run_against_a_hardware_stand_in(ros_env, processes):
    controller = processes.start(["ros2", "run", "regolith_osc_controller", "controller", "--ros-args",
                                  "-p", "follow_tool_geometry:=false"], name="controller")
    policy = processes.start(["ros2", "run", "regolith_policy", "policy", "--ros-args", "-p", "exact_ticks:=false"],
                             name="policy")
    commands = processes.start(["ros2", "topic", "echo", "/osc_command", "--once"], name="echo")
    time.sleep(2.0)
    arm = subprocess.run([sys.executable, "-c", STAND_IN, "1000"], env=ros_env, capture_output=True, text=True,
                         timeout=120)
    assert arm.returncode == 0, arm.stderr[-3000:]
    received = int(arm.stdout.split("efforts received")[1].split()[0])
    assert received > 300  # the controller answered the hardware's states (real time, on a loaded machine)
    commands.wait(timeout=10)
    assert "stiffness" in processes.output(commands)  # the policy acted on hardware topics only
    topics = subprocess.run(["ros2", "topic", "list"], env=ros_env, capture_output=True, text=True, timeout=30).stdout
    for sim_only in ("/clock", "/regolith/points", "/reward_terms", "/terrain"):
        assert sim_only not in topics.split()
    assert controller.poll() is None and policy.poll() is None


def test_ctrl_c_stops_the_graph_cleanly_and_finishes_the_bag(tmp_path, ros_env, shared_cache):
    bag = tmp_path / "bag"
    env = dict(ros_env, REGOLITH_CACHE=shared_cache)
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(GRAPH), *SMALL, "--set", "simulator.episode_duration=30.0",
           "--set", f"recorder.output={bag}"]
    graph = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)
    try:
        lines = []
        for line in graph.stdout:  # until the episode runs
            lines.append(line)
            if "episode 1:" in line:
                break
        time.sleep(4.0)  # some seconds of the episode
        graph.send_signal(signal.SIGINT)
        out, _ = graph.communicate(timeout=60)
    finally:
        if graph.poll() is None:  # (a failed test leaves no node behind)
            conftest.kill_tree(graph)
    out = "".join(lines) + out
    assert graph.returncode == 0, out[-3000:]
    assert "stopped: " in out
    assert (bag / "metadata.yaml").is_file()
    counts = {}
    for m in BagReader(bag).messages():
        counts[m.topic] = counts.get(m.topic, 0) + 1
    # (a lockstep stall, e.g. a message lost at start-up and never asked for again, shows up here)
    assert counts.get("/joint_states", 0) > 100, (counts, out[-4000:])


def test_a_node_killed_mid_run_does_not_take_the_graph_down(tmp_path, ros_env, shared_cache):
    bag = tmp_path / "bag"
    env = dict(ros_env, REGOLITH_CACHE=shared_cache)
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(GRAPH), *SMALL, "--set", "simulator.episode_duration=3.0",
           "--set", "depth_camera.enabled=true", "--set", "depth_camera.rate=5.0", "--set", f"recorder.output={bag}"]
    graph = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                             start_new_session=True)

    def camera() -> int | None:
        """This graph's depth camera (a descendant of its launcher), never another run's."""
        found = [pid for pid in conftest.descendants(graph.pid)
                 if "lib/regolith_sim/depth_camera" in conftest.command_line(pid)]
        assert len(found) <= 1, found  # (`ros2 run`'s command line names the package, not lib/...)
        return found[0] if found else None

    try:
        deadline = time.monotonic() + 120
        pid = None
        while time.monotonic() < deadline and pid is None and graph.poll() is None:
            pid = camera()
            time.sleep(0.5)
        assert pid is not None
        time.sleep(4.0)
        os.kill(pid, signal.SIGKILL)
        out, _ = graph.communicate(timeout=180)
    finally:
        if graph.poll() is None:
            conftest.kill_tree(graph)
    assert "depth_camera exited with code -9" in out
    assert "episode 1 done" in out and "simulator finished (exit code 0)" in out
