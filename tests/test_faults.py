"""Faults over real processes (issue 24): a controller killed while a free-running robot tracks (after
fuzzing it in ik mode), a policy whose actions are not finite, the simulator killed mid-episode and
the trainer killed mid-run. The standard each time: nothing crashes but the killed process, the arm
is held safe, and the graph says what happened (logs, the robot's diagnostics, exit codes)."""

from __future__ import annotations

import collections
import math
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from conftest import RclpyPeer
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from test_controller_node import (
    HOLD_INVALID,
    QOS,
    RosPeer,
    assert_safe,
    command,
    executable,
    stamp_ns,
    start_controller,
)

from regolith_contract import panda
from regolith_msgs.msg import Episode, OscCommand
from regolith_ros.qos import LATCHED_QOS

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "ros2_ws/src/regolith_bringup/config"
HOLDING = "holding (damping, gravity held)"
RESUMED = "effort commands resumed"


class Robot(RosPeer):
    """The test's node: joint states, efforts, poses and the simulator's diagnostics."""

    def __init__(self, name: str):
        super().__init__(name)
        self.listen_to_states()
        self.status: list[DiagnosticStatus] = []
        self.node.create_subscription(DiagnosticArray, "diagnostics", lambda m: self.status.extend(m.status), QOS)

    def speed(self) -> float:
        return float(np.max(np.abs(self.states[-1].velocity)))

    def t(self) -> int:
        return stamp_ns(self.states[-1].header.stamp)


def test_a_free_running_robot_holds_when_its_controller_dies_and_hands_back(ros_env, processes):
    sim = processes.start([sys.executable, executable("regolith_sim", "simulator"), "--ros-args",
                           "-p", "mode:=free_running", "-p", "particles:=200", "-p", "terrain:=flat",
                           "-p", "tool:=specialist", "-p", "episode_duration:=120.0"], name="simulator", env=ros_env)
    ctl = start_controller(processes, ros_env, "use_sim_time:=true", "mode:=ik")
    robot = Robot("test_robot")
    rng = np.random.default_rng(24)
    try:
        assert robot.spin_until(lambda: len(robot.efforts) > 20 and len(robot.poses) > 20 and robot.status, 90.0), \
            processes.dump()
        # 1. Fuzz the ik controller: garbage and valid extreme commands for 2 s of wall time.
        nasty = [math.nan, math.inf, -math.inf, 1e300, -5.0, 1e4]
        started, sent, peak = time.monotonic(), 0, 0.0
        while time.monotonic() - started < 2.0:
            t = robot.t()
            translation = list(rng.normal(size=3))
            translation = list(0.249 * np.array(translation) / np.linalg.norm(translation))  # extreme, valid
            quat, mode = [0.0, 0.0, 0.0, 1.0], OscCommand.MODE_IK
            kind = sent % 5
            if kind == 0:
                translation[rng.integers(3)] = float(rng.choice(nasty))
            elif kind == 1:
                quat = list(rng.normal(size=4) * 3)
            elif kind == 2:
                mode = int(rng.choice([OscCommand.MODE_ADAPTIVE, 7, 255]))
            robot.command_pub.publish(command(t, mode=mode, translation=translation, quat=quat))
            sent += 1
            robot.spin_for(0.02)
            peak = max(peak, float(np.max(np.abs(robot.states[-1].velocity) / panda.QD_MAX)))
        assert ctl.poll() is None and sim.poll() is None, processes.dump()
        for msg in robot.efforts:
            assert_safe(msg)
        assert any(m.status == HOLD_INVALID for m in robot.efforts), \
            collections.Counter(m.status for m in robot.efforts)
        assert peak < 1.0, peak  # (valid 0.249 m commands in random directions among the garbage)

        # 2. Track: 3 cm along y re-sent at 50 Hz; the arm moves. Then the controller dies (SIGKILL).
        deadline = time.monotonic() + 1.0
        while time.monotonic() < deadline:
            robot.command_pub.publish(command(robot.t(), mode=OscCommand.MODE_IK, translation=(0.0, 0.03, 0.0)))
            robot.spin_for(0.02)
        assert robot.speed() > 0.1, robot.speed()
        ctl.send_signal(signal.SIGKILL)
        ctl.wait(timeout=10)
        q_kill = np.array(robot.states[-1].position)
        out = processes.wait_for_output(sim, HOLDING, timeout=10)
        assert "effort_timeout 0.1 s" in out.split(HOLDING)[1].splitlines()[0], out[-2000:]
        # held: the arm comes to rest near where it was (the last command applied forever swept
        # joint 1 by 2.9 rad in 6 s), and stays there
        assert robot.spin_until(lambda: robot.speed() < 0.02, 5.0), robot.speed()
        q_rest = np.array(robot.states[-1].position)
        assert np.abs(q_rest - q_kill).max() < 0.3, (q_rest - q_kill)
        robot.spin_for(1.0)
        assert np.abs(np.array(robot.states[-1].position) - q_rest).max() < 0.02  # (what damping leaves of 0.02 rad/s)
        last = robot.status[-1]
        assert last.level == DiagnosticStatus.WARN and last.message.startswith("holding: "), last
        values = {kv.key: kv.value for kv in last.values}
        assert values["holding"] == "true" and values["holds"] == "1", values

        # 3. A new controller: commands resume, control is handed back, the arm holds its pose. It
        # starts once the killed one has left the graph (its DDS lease ran out): a participant
        # started while a SIGKILLed one is still listed matched nothing in 30 s in one CI run (0
        # joint states, no latched episode), as a real driver's restart would wait for the old one.
        assert robot.spin_until(lambda: robot.node.count_publishers("joint_effort_command") == 0, 60.0), \
            "the killed controller never left the graph"
        start_controller(processes, ros_env, "use_sim_time:=true", "mode:=ik")
        out = processes.wait_for_output(sim, RESUMED, timeout=30)
        assert robot.spin_until(lambda: robot.status[-1].level == DiagnosticStatus.OK, 10.0)
        q_back = np.array(robot.states[-1].position)
        assert np.abs(q_back - q_rest).max() < 0.05
        robot.spin_for(1.0)
        assert robot.speed() < 0.05 and np.abs(np.array(robot.states[-1].position) - q_back).max() < 5e-3
    finally:
        robot.close()
    assert processes.stop(sim) == 0
    out = processes.output(sim)
    # One log line per hold and per hand-back (holds are logged once, not per step): the kill's hold,
    # which lasts until the new controller answers, and at most brief ones while the new controller
    # starts (one of 12 ms, 3 steps, in a CI run: its first answer 0.1 s late)
    holds = re.search(r"\d+ steps held \((\d+) holds\)", out)
    assert holds and out.count(HOLDING) == int(holds.group(1)) == out.count(RESUMED), out[-3000:]
    lasted = [float(x) for x in re.findall(RESUMED + r" after ([0-9.]+) s", out)]
    assert lasted[0] > 1.0 and all(x < 0.5 for x in lasted[1:]), lasted


# --- a policy that acts NaN, the simulator and the trainer killed --------------------------------------
GRAPH_SMALL = ["simulator.particles=300", "simulator.iterations=2", "simulator.pointcloud_rate=5.0",
               "simulator.tool=specialist", "simulator.episode_start_delay=0.3", "depth_camera.enabled=false"]


def dreamer_export(path: Path, fill: float) -> Path:
    """A DreamerV3 policy export (debug preset, the policy node's 18-D adaptive mode) with every weight `fill`."""
    import torch

    from regolith_policy.dreamer import Agent, Space, make_config
    agent = Agent({"proprio": Space((23,), "float32")}, 18, make_config("debug"), device="cpu")
    with torch.no_grad():
        for p in agent.modules.parameters():
            p.fill_(fill)
    return agent.export_policy(path)


@pytest.fixture(scope="module")
def bad_policies(tmp_path_factory):
    """All-NaN weights, and finite weights of 3e38 whose products overflow: it loads and acts NaN."""
    import torch
    torch.set_num_threads(1)
    folder = tmp_path_factory.mktemp("policies")
    return {"nan": dreamer_export(folder / "nan.safetensors", math.nan),
            "overflow": dreamer_export(folder / "overflow.safetensors", 3e38)}


def test_the_agent_interface_refuses_non_finite_weights_and_actions(bad_policies, ros_env):
    from regolith_policy.agents import make_agent
    from regolith_policy.interface import AgentObservation, CheckpointError, NonFiniteAction
    with pytest.raises(CheckpointError, match=r"nan\.safetensors: \d+ of \d+ weight tensors hold NaN"):
        make_agent("dreamer", 18, str(bad_policies["nan"]))
    obs = AgentObservation(time=0.0, q=panda.Q_DEFAULT.copy(), qd=np.zeros(7), tau=np.zeros(7),
                           tcp=np.array([0.5, 0.0, 0.3]), rotation=np.eye(3), mouth_direction=np.array([1.0, 0, 0]))
    for low_precision in (False, True):
        agent = make_agent("dreamer", 18, str(bad_policies["overflow"]), low_precision=low_precision)
        with pytest.raises(NonFiniteAction, match="not finite"):
            agent.act(obs)
        assert agent._first  # the carry it came from is dropped
    # the node refuses the all-NaN checkpoint at start-up with one clear line (exit 2), as any bad one
    out = subprocess.run([sys.executable, executable("regolith_policy", "policy"), "--ros-args", "-p", "agent:=dreamer",
                          "-p", f"checkpoint:={bad_policies['nan']}"], env=ros_env, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 2 and "hold NaN or infinite values" in out.stderr and "Traceback" not in out.stderr, \
        out.stdout[-2000:] + out.stderr[-2000:]


def graph_until(cmd: list[str], env: dict, marker: str, timeout: float) -> tuple[subprocess.Popen, list[str]]:
    """The launcher started, its output read until a line contains `marker`."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)
    lines, deadline = [], time.monotonic() + timeout
    for line in proc.stdout:
        lines.append(line)
        if marker in line or time.monotonic() > deadline:
            break
    assert marker in "".join(lines), "".join(lines)[-4000:]
    return proc, lines


def node_pid(lines: list[str], name: str) -> int:
    return int(re.search(rf"\[graph\] started {name}: .* \(pid (\d+)\)", "".join(lines)).group(1))


def kill_node_of_graph(cmd: list[str], env: dict, marker: str, timeout: float, node: str,
                       after=None) -> str:
    """Start the graph, wait for `marker`, then for after() (if given) to return, SIGKILL `node`; the
    launcher's whole output once it has stopped. Asserts that it names the killed node and that
    every other node exited 0."""
    graph, lines = graph_until(cmd, env, marker, timeout=timeout)
    try:
        if after is not None:
            after()
        os.killpg(node_pid(lines, node), signal.SIGKILL)
        out, _ = graph.communicate(timeout=120)
    finally:
        if graph.poll() is None:
            os.killpg(graph.pid, signal.SIGKILL)
    out = "".join(lines) + out
    assert f"[graph] shutting down: {node} finished (exit code -9)" in out, out[-4000:]
    codes = dict(re.findall(r"(\w+) rc=(-?\d+)", out.split("[graph] stopped: ")[1].splitlines()[0]))
    assert codes.pop(node) == "-9" and set(codes.values()) == {"0"}, (codes, out[-6000:])  # (the output: a CI
    # run once had the policy die by SIGSEGV at this point, 2026-12-25, and kept nothing else to read)
    return out


class SimClock(RclpyPeer):
    """The test's node on the graph's /episode and /clock (and nothing else: no writer that the
    simulator's wait for the policy could take for the policy's): how far the episode has gone."""

    def __init__(self, name: str):
        super().__init__(name)
        self.start_ns: int | None = None
        self.now_ns: int | None = None
        self.node.create_subscription(Episode, "episode", self._on_episode, LATCHED_QOS)
        # best effort: a reader that never holds the simulator's writer back
        self.node.create_subscription(Clock, "clock", self._on_clock, qos_profile_sensor_data)

    def _on_episode(self, msg: Episode) -> None:
        self.start_ns = stamp_ns(msg.header.stamp)

    def _on_clock(self, msg: Clock) -> None:
        self.now_ns = stamp_ns(msg.clock)

    def wait_for_episode_time(self, seconds: float, timeout: float) -> None:
        """Until the clock is `seconds` past the episode's start (timeout: wall seconds)."""
        if not self.spin_until(lambda: None not in (self.start_ns, self.now_ns)
                               and self.now_ns - self.start_ns >= seconds * 1e9, timeout):
            raise AssertionError(f"episode time {seconds} s not reached in {timeout} s: start {self.start_ns}, "
                                 f"clock {self.now_ns} (ns)")


HELD_EPISODE_TIME = 1.5  # s of sim time the NaN policy is held before the simulator is killed


def test_a_policy_acting_nan_is_held_then_the_simulator_dies_mid_episode(bad_policies, tmp_path, ros_env):
    from test_graph import read, stamp
    bag = tmp_path / "bag"
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(CONFIG / "graph.yaml")]
    for s in [*GRAPH_SMALL, "simulator.episode_duration=30.0", "policy.agent=dreamer",
              f"policy.checkpoint={bad_policies['overflow']}", f"recorder.output={bag}"]:
        cmd += ["--set", s]
    # the graph says what happened, and nothing but the simulator crashed (HELD_EPISODE_TIME of the
    # episode held first: sim time, read from /clock; the graph on a loaded 2-core machine made 0.28 s
    # of it in 3 s of wall time, too few ticks for the checks below)
    clock = SimClock("fault_clock")
    try:
        out = kill_node_of_graph(cmd, dict(ros_env, REGOLITH_CACHE=str(tmp_path / "cache")),
                                 "refusing the agent's action", 180, "simulator",
                                 after=lambda: clock.wait_for_episode_time(HELD_EPISODE_TIME, timeout=300))
    finally:
        clock.close()
    assert out.count("refusing the agent's action") == 1, out[-4000:]  # logged once, not per tick
    assert re.search(r"\[policy\].* 0 actions \(0 skipped, \d+ resent, [1-9]\d* non-finite held", out), out[-3000:]
    assert "controller stopped (zero torque sent)" in out
    # the bag (finished by the recorder): the policy never published an action, the arm held still
    data = read(bag, ["/osc_command", "/joint_states"])
    commands, states = data["/osc_command"], data["/joint_states"]
    assert len({stamp(m) for m in commands}) >= 25, len(commands)  # a hold answered every tick (lockstep went on)
    for m in commands:
        assert len(m.action) == 0 and np.isfinite(m.stiffness).all()
        tr = m.displacement.translation
        assert math.hypot(tr.x, tr.y, tr.z) < 0.01
    speeds = [float(np.abs(m.velocity).max()) for m in states]  # (the hold settles the start: 0.09 rad/s at most)
    assert max(speeds) < 0.15 and max(speeds[-25:]) < 0.05, (max(speeds), speeds[-25:])


def test_killing_the_trainer_mid_run_stops_the_graph_cleanly(tmp_path, ros_env):
    cmd = ["ros2", "run", "regolith_bringup", "graph", str(CONFIG / "train.yaml")]
    for s in [*GRAPH_SMALL, "simulator.episode_duration=0.4", "simulator.seed=0", f"trainer.logdir={tmp_path / 'run'}",
              "trainer.preset=debug", "trainer.config={run: {batch_size: 4, batch_length: 8, train_ratio: 16}}",
              "trainer.steps=100000", f"recorder.output={tmp_path / 'bag'}"]:
        cmd += ["--set", s]
    out = kill_node_of_graph(cmd, dict(ros_env, REGOLITH_CACHE=str(tmp_path / "cache")), "episode 2:", 240, "trainer")
    # lockstep: the simulator waited for the dead trainer's commands (nothing moved) and stopped cleanly
    assert re.search(r"\[simulator\].* stopped after \d+ steps", out) and "controller stopped" in out, out[-3000:]
    assert (tmp_path / "bag" / "metadata.yaml").is_file()
