"""regolith_ros: the QoS profiles equal docs/interfaces.md's, stamps convert as rclpy does, a typed
config declares one read-only parameter per field, a polled subscription is taken by its owner's
thread and never by the executor, garbage episode announcements are rejected, and run_node's exit
codes and shutdown."""

from __future__ import annotations

import dataclasses
import re
import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import pytest
import rclpy
import rclpy.time
from rclpy.context import Context
from rclpy.node import Node

from regolith_ros import parameters as P
from regolith_ros.episodes import EpisodeAnnouncements, checked_stamp_ns, sim_now_ns
from regolith_ros.qos import TOPIC_QOS, describe
from regolith_ros.stamps import ns_to_stamp, stamp_to_ns

DOCS = Path(__file__).resolve().parents[1] / "docs/interfaces.md"


def test_qos_profiles_are_the_documented_ones():
    documented = {}
    for line in DOCS.read_text().splitlines():
        cells = [c.strip() for c in line.split(" | ")]
        if line.startswith("| `/") and len(cells) >= 6 and cells[4].startswith("reliable"):
            documented[cells[0].strip("| `")] = re.match(r"reliable, (keep last \d+|transient local)", cells[4])[0]
    assert documented == {topic: describe(profile) for topic, profile in TOPIC_QOS.items()}


@pytest.mark.parametrize("t_ns", [0, 1, 999_999_999, 1_000_000_000, 3_000_000_007, 2**62])
def test_stamps_convert_as_rclpy_does(t_ns):
    expected = rclpy.time.Time(nanoseconds=t_ns).to_msg()
    stamp = ns_to_stamp(t_ns)
    assert (stamp.sec, stamp.nanosec) == (expected.sec, expected.nanosec)
    assert stamp_to_ns(stamp) == t_ns


def test_negative_stamps_are_refused():
    with pytest.raises(ValueError):
        ns_to_stamp(-1)


@dataclasses.dataclass(frozen=True)
class _Config:
    rate_hz: float = 50.0
    names: tuple[str, ...] = ("a", "b")
    flag: bool = True


_RULES = P.NodeRules("toy", {"rate_hz": P.positive, "names": P.Items(P.name, min_length=1), "flag": P.Flag()})


@pytest.fixture
def node_factory():
    ctx = Context()
    rclpy.init(context=ctx)
    nodes = []

    def make(**overrides):
        from rclpy.parameter import Parameter
        node = Node("toy", context=ctx, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        nodes.append(node)
        return node
    yield make
    for node in nodes:
        node.destroy_node()
    rclpy.shutdown(context=ctx)


def _episode(episode_id: int, sec: int, nanosec: int = 0):
    return types.SimpleNamespace(episode_id=episode_id,
                                 header=types.SimpleNamespace(stamp=types.SimpleNamespace(sec=sec, nanosec=nanosec)))


def test_garbage_episode_announcements_are_rejected_and_restarts_taken():
    period = 20_000_000
    episodes = EpisodeAnnouncements()  # (1 s of lead at most)
    assert episodes.take(_episode(1, 0)) == 0  # nothing seen yet: any well-formed start
    for t in range(0, 5_000_000_000, 4_000_000):  # 5 s of states at 250 Hz
        episodes.state(t)
    newest = 4_996_000_000
    with pytest.raises(ValueError, match=r"episode 9 rejected \(#1\).*1000.000 s.*995.004 s after the newest"):
        episodes.take(_episode(9, 1000))
    with pytest.raises(ValueError, match=r"rejected \(#2\): malformed stamp sec=5 nanosec=1000000000"):
        episodes.take(_episode(2, 5, 1_000_000_000))
    with pytest.raises(ValueError, match="malformed stamp sec=-1"):
        episodes.take(_episode(2, -1))
    assert episodes.rejected == 3
    # at the edge: a start exactly 1 s after the newest state is taken, 1 ns later is not
    edge = newest + 1_000_000_000
    with pytest.raises(ValueError):
        episodes.take(_episode(2, *divmod(edge + 1, 1_000_000_000)))
    assert episodes.take(_episode(2, *divmod(edge, 1_000_000_000))) == edge
    # a garbage state at 0 does not tighten the check (the largest stamp counts)
    episodes.state(0)
    assert episodes.take(_episode(3, *divmod(edge + period, 1_000_000_000))) == edge + period
    # a restarted simulator: time goes back to 0, the same id and start as the first run's
    assert episodes.take(_episode(1, 0)) == 0
    episodes.state(0)
    assert episodes.take(_episode(2, 0, 5 * period)) == 5 * period
    # a stall: the node took no state for 10 s of sim time, its clock (the newest /clock) went on
    stalled = EpisodeAnnouncements()
    stalled.state(2_000_000_000)
    with pytest.raises(ValueError, match="8.020 s after the newest joint state or clock"):
        stalled.take(_episode(4, 10, 20_000_000))  # without the clock: rejected
    assert stalled.take(_episode(4, 10, 20_000_000), now_ns=10_000_000_000) == 10_020_000_000
    with pytest.raises(ValueError, match="990.000 s after"):
        stalled.take(_episode(5, 2000), now_ns=1_010_000_000_000)  # the clock loosens, still bounded
    with pytest.raises(ValueError, match="must be > 0"):
        EpisodeAnnouncements(0)
    assert checked_stamp_ns(types.SimpleNamespace(sec=3, nanosec=7)) == 3_000_000_007
    clock = types.SimpleNamespace(ros_time_is_active=False, now=lambda: types.SimpleNamespace(nanoseconds=5))
    assert sim_now_ns(clock) is None  # the wall clock: no sim time to compare with
    clock.ros_time_is_active = True
    assert sim_now_ns(clock) == 5


def test_declare_config_declares_every_field_read_only_and_builds_the_config(node_factory):
    node = node_factory(rate_hz=10)  # an integer for a float
    config = P.declare_config(node, _Config, _RULES)
    assert config == _Config(rate_hz=10.0) and isinstance(config.rate_hz, float)
    assert sorted(node._parameters) == sorted(["flag", "names", "rate_hz", "use_sim_time",
                                               "start_type_description_service"])
    assert all(node.describe_parameter(n).read_only for n in ("flag", "names", "rate_hz"))
    with pytest.raises(P.ParameterError, match="'rate_hz' = -1.0"):
        P.declare_config(node_factory(rate_hz=-1.0), _Config, _RULES)
    with pytest.raises(ValueError, match="no rule"):
        P.declare_config(node_factory(), _Config, P.NodeRules("toy", {"rate_hz": P.positive}))


def test_a_polled_subscription_is_taken_by_its_owners_thread_never_by_the_executor(node_factory):
    import threading

    from rclpy.executors import SingleThreadedExecutor
    from std_msgs.msg import Int32

    from regolith_ros.polled import PolledSubscription
    from regolith_ros.qos import STATE_QOS

    writer, reader = node_factory(), node_factory()
    got = []
    sub = PolledSubscription(reader, Int32, "/polled_test", STATE_QOS,
                             lambda msg: got.append((msg.data, threading.current_thread())))
    pub = writer.create_publisher(Int32, "/polled_test", STATE_QOS)
    executor = SingleThreadedExecutor(context=writer.context)
    executor.add_node(writer)
    executor.add_node(reader)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    try:
        deadline = time.monotonic() + 10.0
        while sub.get_publisher_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert sub.topic_name == "/polled_test" and sub.get_publisher_count() == 1
        for k in range(3):
            pub.publish(Int32(data=k))
        time.sleep(0.3)  # the executor spins all the while
        assert got == []  # ... and never took them
        taken, deadline = 0, time.monotonic() + 10.0
        while taken < 3 and time.monotonic() < deadline:
            taken += sub.take(timeout=1.0)
        assert taken == 3 and got == [(k, threading.current_thread()) for k in range(3)]

        began = time.monotonic()
        assert sub.take(timeout=0.2) == 0 and 0.15 < time.monotonic() - began < 2.0  # nothing: the timeout
        threading.Timer(0.1, sub.wake).start()
        began = time.monotonic()
        assert sub.take(timeout=5.0) == 0 and time.monotonic() - began < 2.0  # woken early
        pub.publish(Int32(data=7))
        deadline = time.monotonic() + 10.0
        while len(got) < 4 and time.monotonic() < deadline:
            sub.take(timeout=0.5)
        assert got[-1][0] == 7  # still works after a wake
        sub.destroy()
        assert sub.take(timeout=0.2) == 0  # destroyed: nothing more, no error
    finally:
        executor.shutdown(timeout_sec=2.0)
        spinner.join(timeout=2.0)


def test_a_renamed_parameter_is_refused_naming_the_new_one(node_factory):
    rules = dataclasses.replace(_RULES, renamed={"period_hz": "rate_hz"})
    with pytest.raises(P.ParameterError, match="'period_hz' = 5.0 is not allowed: toy's 'period_hz' was "
                                               "renamed 'rate_hz'"):
        P.declare_config(node_factory(period_hz=5.0), _Config, rules)  # ROS alone would ignore it
    with pytest.raises(P.ParameterError, match="renamed 'rate_hz'"):
        rules.validate({"period_hz": 5.0})  # what the launcher checks a graph with
    assert P.declare_config(node_factory(rate_hz=5.0), _Config, rules) == _Config(rate_hz=5.0)


def test_node_log_throttles_per_key_and_gives_each_severity_its_own_call_site():
    from regolith_ros.logs import NodeLog
    seen, now = [], [0.0]
    logger = types.SimpleNamespace(**{level: (lambda text, level=level: seen.append((level, text)))
                                      for level in ("info", "warn", "error")})
    log = NodeLog(logger, 1.0, clock=lambda: now[0])
    log("warn", "a", "k")
    log("warn", "b", "k")  # within a second of "a": dropped
    log("info", "c", "other")
    log("error", "d")  # no key: never throttled
    now[0] = 1.5
    log("warn", "e", "k")
    assert seen == [("warn", "a"), ("info", "c"), ("error", "d"), ("warn", "e")]
    with pytest.raises(ValueError, match="unknown log level"):
        log("debug", "f")
    real = NodeLog(rclpy.logging.get_logger("node_log_test"))
    for level in ("info", "warn", "error", "info"):  # rclpy raises for one call site whose severity changes
        real(level, f"a {level} message")


RUNNER = textwrap.dedent("""
    import sys, time
    from rclpy.node import Node
    from regolith_ros.run import run_node

    class Toy(Node):
        def __init__(self):
            super().__init__("toy")
            if self.declare_parameter("fail", False).value:
                raise ValueError("fail is true")

    def stop(node, executor):
        print("on_stop", flush=True)

    sys.exit(run_node(Toy, name="toy", on_ready=lambda node: print("ready", flush=True), on_stop=stop))
""")


def _run(*ros_args):
    return subprocess.Popen([sys.executable, "-c", RUNNER, "--ros-args", *ros_args], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def test_run_node_refuses_bad_arguments_and_parameters_with_exit_2_and_one_line():
    for args, expected in ((("-p", "fail:=true"), "[toy] invalid parameters: fail is true"),
                           (("--params-file", "/nowhere.yaml"), "[toy] invalid parameters: --params-file")):
        out, _ = _run(*args).communicate(timeout=60)
        assert out.strip().startswith(expected) and len(out.strip().splitlines()) == 1, out


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_run_node_stops_cleanly_on_a_signal(sig):
    proc = _run()
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(0.2)
    proc.send_signal(sig)
    out, _ = proc.communicate(timeout=30)
    assert proc.returncode == 0 and out.strip() == "on_stop", out
