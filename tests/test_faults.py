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
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from regolith_msgs.msg import OscCommand
from regolith_sim import panda

from test_controller_node import (HOLD_INVALID, QOS, RosPeer, assert_safe, command, executable, start_controller,
                                  stamp_ns)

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
        assert any(m.status == HOLD_INVALID for m in robot.efforts), collections.Counter(m.status for m in robot.efforts)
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

        # 3. A new controller: commands resume, control is handed back, the arm holds its pose.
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
    assert out.count(HOLDING) == 1 and out.count(RESUMED) == 1, out[-3000:]
    assert re.search(r"\d+ steps held \(1 holds\)", out), out[-2000:]
