"""The policy node as a separate process on /episode: the test process plays the simulator and the
controller (a latched regolith_msgs/Episode and tool, joint states and ee_poses on control ticks)
and reads what the node publishes on /osc_command.

The node runs the scripted baseline (config/policy.yaml's defaults). Its action is a pure function
of the pose, the tool and the time since the agent's reset (a phase moves on after phase_timeout,
3 s, when its target is not reached), so with one pose held still an episode's commands repeat
exactly from episode to episode: the tick at an episode's start must give the first episode's first
action (the agent reset there), a state of the previous episode that comes after the new /episode
must still be that episode's, and a tool mounted again mid-episode must start nothing
(docs/interfaces.md, regolith_policy.acting.Acting.new_episode). Each answer is stamped with its
state, one per state; a repeated ee_pose gets the command sent already.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest
from conftest import RclpyPeer
from geometry_msgs.msg import Point, PoseStamped
from rclpy.duration import Duration
from sensor_msgs.msg import JointState
from test_controller_node import executable, ns_to_stamp, stamp_ns

from regolith_contract import panda
from regolith_msgs.msg import Episode, OscCommand, ToolGeometry
from regolith_ros.qos import LATCHED_QOS, STATE_QOS

S = 1_000_000_000
TICK = 20_000_000  # control_rate_hz 50
T1 = 10 * S  # episode 1's start (any control tick)
# the tool point held still, flange z up: far from every phase's target, so only time moves a phase on
TCP, XYZW = (0.3, 0.2, 0.4), (0.0, 0.0, 0.0, 1.0)
REPLY_TIMEOUT = 30.0  # s of wall time for one answer: a start-up on a loaded 2-core machine, not a tolerance


class StandIn(RclpyPeer):
    """The simulator and controller of the node's topics, in a context of the test's own."""

    def __init__(self):
        super().__init__("policy_stand_in")
        # the node's own profiles (regolith_ros.qos): latched episode and tool, reliable states
        self.episode_pub = self.node.create_publisher(Episode, "episode", LATCHED_QOS)
        self.tool_pub = self.node.create_publisher(ToolGeometry, "tool/geometry", LATCHED_QOS)
        self.state_pub = self.node.create_publisher(JointState, "joint_states", STATE_QOS)
        self.pose_pub = self.node.create_publisher(PoseStamped, "ee_pose", STATE_QOS)
        self.commands: list[OscCommand] = []
        self.command_sub = self.node.create_subscription(OscCommand, "osc_command", self.commands.append, STATE_QOS)

    def wait_for_policy(self, timeout: float) -> None:
        """Until every topic between the two is matched both ways: DDS drops what a reader not yet
        matched would have got, and a lost state would be a lost tick."""
        def matched() -> bool:
            return (all(p.get_subscription_count() > 0 for p in
                        (self.episode_pub, self.tool_pub, self.state_pub, self.pose_pub))
                    and self.command_sub.get_publisher_count() > 0)
        assert self.spin_until(matched, timeout), "the policy node's topics were not matched"

    def announce(self, episode: Episode) -> None:
        """A latched message the node has acknowledged (held by its reader) before any later state:
        the simulator's own order (its node takes /episode first of what waits)."""
        self.episode_pub.publish(episode)
        assert self.episode_pub.wait_for_all_acked(Duration(seconds=REPLY_TIMEOUT))

    def mount(self, tool: ToolGeometry) -> None:
        self.tool_pub.publish(tool)
        assert self.tool_pub.wait_for_all_acked(Duration(seconds=REPLY_TIMEOUT))

    def tick(self, t_ns: int, pose_again: bool = False) -> OscCommand:
        """The joint state and ee_pose stamped t_ns (only the pose, again: the controller asking for
        a command it may have lost); the node's answer stamped t_ns."""
        before = len(self.commands)
        if not pose_again:
            self.state_pub.publish(joint_state(t_ns))
        self.pose_pub.publish(pose(t_ns))
        answered = self.spin_until(lambda: any(stamp_ns(m.header.stamp) == t_ns for m in self.commands[before:]),
                                   REPLY_TIMEOUT)
        assert answered, f"no /osc_command for t={t_ns * 1e-9:.3f} s"
        self.spin_until(lambda: False, 0.05)  # (a second answer to one state would show up here)
        answers = [m for m in self.commands[before:] if stamp_ns(m.header.stamp) == t_ns]
        assert len(answers) == 1 and len(self.commands) == before + 1, \
            [stamp_ns(m.header.stamp) * 1e-9 for m in self.commands[before:]]
        return answers[0]



def joint_state(t_ns: int) -> JointState:
    msg = JointState()
    ns_to_stamp(msg.header.stamp, t_ns)
    msg.name = list(panda.JOINT_NAMES)
    msg.position = [float(x) for x in panda.Q_DEFAULT]
    msg.velocity = [0.0] * 7
    msg.effort = [0.0] * 7
    return msg


def pose(t_ns: int) -> PoseStamped:
    msg = PoseStamped()
    ns_to_stamp(msg.header.stamp, t_ns)
    msg.header.frame_id = "panda_link0"
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = TCP
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = XYZW
    return msg


def episode(episode_id: int, start_ns: int, tool: str = "specialist", seed: int = 7) -> Episode:
    msg = Episode(episode_id=episode_id, seed=seed, tool=tool, terrain="flat")
    ns_to_stamp(msg.header.stamp, start_ns)
    return msg


def tool(t_ns: int) -> ToolGeometry:
    """A 6 cm box below the flange, its mouth along flange x: the scripted plan uses the centre
    point and the vertices (how deep it digs)."""
    msg = ToolGeometry(name="box")
    ns_to_stamp(msg.header.stamp, t_ns)
    msg.mesh.vertices = [Point(x=x, y=y, z=z) for x in (-0.03, 0.03) for y in (-0.03, 0.03) for z in (0.0, 0.06)]
    msg.tool_center_point = Point(x=0.03, y=0.0, z=0.06)
    msg.mouth_direction.x = 1.0
    msg.mass = 0.2
    msg.inertia = [1e-4, 0.0, 0.0, 0.0, 1e-4, 0.0, 0.0, 0.0, 1e-4]
    return msg


def action(msg: OscCommand) -> np.ndarray:
    a = np.array(msg.action)
    assert a.shape == (18,) and np.all(np.isfinite(a)), a
    return a


@pytest.fixture
def policy(ros_env, processes):
    """The policy node (scripted, adaptive mode, exact ticks) and the test's stand-in, matched."""
    proc = processes.start([sys.executable, executable("regolith_policy", "policy")], name="policy", env=ros_env)
    stand_in = StandIn()
    try:
        processes.wait_for_output(proc, "policy ready", timeout=120)  # (a loaded machine)
        stand_in.wait_for_policy(timeout=60)
        yield proc, stand_in
    finally:
        stand_in.close()


def test_each_episode_restarts_the_agent_at_its_own_start_and_episodes_do_not_mix(policy, processes):
    proc, sim = policy
    sim.announce(episode(1, T1))
    sim.mount(tool(T1))
    # episode 1: approach while t < 3 s after its start (phase_timeout), then insert
    ep1 = {dt: sim.tick(T1 + dt) for dt in (0, 1 * S, 2 * S)}
    sim.mount(tool(T1 + 2 * S + TICK))  # the same tool mounted again mid-episode: no new episode (announced ones rule)
    ep1[3 * S + TICK] = sim.tick(T1 + 3 * S + TICK)
    approach, insert = action(ep1[0]), action(ep1[3 * S + TICK])
    assert np.array_equal(action(ep1[1 * S]), approach) and np.array_equal(action(ep1[2 * S]), approach)
    assert not np.array_equal(insert[6:12], approach[6:12])  # (each phase its own stiffness)

    # episode 2 announced at T2; a state of episode 1 coming after the announcement is still episode 1's
    t2 = T1 + 4 * S
    sim.announce(episode(2, t2))
    late = sim.tick(t2 - 10 * TICK)
    assert np.array_equal(action(late), insert), "a late state of episode 1 was taken as episode 2's"
    # from T2 on: the agent reset there (not reset, it would go on inserting)
    ep2 = {dt: sim.tick(t2 + dt) for dt in (0, 1 * S, 3 * S + TICK)}
    for dt, msg in ep2.items():
        assert np.array_equal(action(msg), action(ep1[dt])), f"episode 2 at +{dt * 1e-9:.2f} s: not as episode 1"
        assert msg.header.frame_id == "panda_link0" and msg.mode == OscCommand.MODE_ADAPTIVE
        assert list(msg.stiffness) == list(ep1[dt].stiffness) and list(msg.damping_ratio) == list(ep1[dt].damping_ratio)

    # the controller asking again for a tick answered already: the same command, no new action
    again = sim.tick(t2 + 3 * S + TICK, pose_again=True)
    assert again == ep2[3 * S + TICK]

    out = processes.output(proc)
    assert "episode 1 (tool 'specialist', seed 7) starts at t=10.000 s" in out, out[-3000:]
    assert "episode 2 (tool 'specialist', seed 7) starts at t=14.000 s" in out, out[-3000:]
    assert "new episode (tool" not in out  # no tool started one
    assert processes.stop(proc) == 0
    # the final report: every tick acted on, the repeated pose answered from what was sent
    out = processes.output(proc)
    assert "8 actions (0 skipped, 1 resent, 0 non-finite held)" in out, out[-2000:]


def test_a_malformed_episode_is_logged_and_survived(policy, processes):
    """An Episode with nothing but a stamp in it (id 0, no tool or terrain name, a negative seed) and
    that stamp off the control ticks: the node says so and lives on. It reads only the stamp: the
    episode begins at the first tick at or after it, the ticks before it stay the running episode's.
    Garbage stamps (far after the newest state, or not a valid time) are rejected: nothing resets."""
    proc, sim = policy
    sim.announce(episode(1, T1))
    first = action(sim.tick(T1))
    later = T1 + 3 * S + TICK
    insert = action(sim.tick(later))
    start = later + 2 * S + TICK // 2  # between two ticks
    assert np.array_equal(action(sim.tick(start - TICK // 2 - TICK)), insert)
    far, bad = episode(7, start + 100 * S), episode(8, T1)
    bad.header.stamp.nanosec = 1_500_000_000
    for garbage in (far, bad):
        sim.announce(garbage)
    sim.announce(episode(0, start, tool="", seed=-1))
    assert np.array_equal(action(sim.tick(start - TICK // 2)), insert)  # before it: episode 1 still
    assert np.array_equal(action(sim.tick(start + TICK // 2)), first)  # the first tick after: a fresh agent
    assert proc.poll() is None
    out = processes.output(proc)
    assert f"episode 0 (tool '', seed -1) starts at t={start * 1e-9:.3f} s" in out, out[-3000:]
    assert "episode 7 rejected (#1): starts at t=115.030 s, 100.030 s after the newest joint state" in out, out[-3000:]
    assert "episode 8 rejected (#2): malformed stamp sec=10 nanosec=1500000000" in out, out[-3000:]
    assert "episode 7 (tool" not in out and "episode 8 (tool" not in out
    assert "Traceback" not in out
    assert processes.stop(proc) == 0


def test_without_episodes_each_mounted_tool_starts_one(policy, processes):
    """Hardware, where no /episode comes: a newly mounted tool starts an episode at its stamp."""
    proc, sim = policy
    sim.mount(tool(T1))
    first = action(sim.tick(T1))
    insert = action(sim.tick(T1 + 3 * S + TICK))
    assert not np.array_equal(insert, first)
    sim.mount(tool(T1 + 4 * S))
    assert np.array_equal(action(sim.tick(T1 + 4 * S)), first)  # reset there
    out = processes.output(proc)
    assert "new episode (tool 'box'): the agent resets at t=14.000 s" in out, out[-3000:]
    assert processes.stop(proc) == 0
