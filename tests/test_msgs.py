"""regolith_msgs: generated types, CDR serialization, and a round trip between two processes."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message

from regolith_msgs.msg import ExcavationMetrics, JointEffortCommand, OscCommand, RewardTerms
from regolith_msgs.srv import ResetEpisode


def make_command() -> OscCommand:
    msg = OscCommand()
    msg.header.stamp.sec = 12
    msg.header.stamp.nanosec = 340_000_000
    msg.header.frame_id = "panda_link0"
    msg.mode = OscCommand.MODE_ADAPTIVE
    msg.displacement.translation.x = 0.01
    msg.displacement.translation.z = -0.025
    msg.displacement.rotation.z = np.sin(0.05)
    msg.displacement.rotation.w = np.cos(0.05)
    msg.stiffness = [10.0, 20.0, 30.0, 40.5, 50.25, 250.0]
    msg.damping_ratio = [0.5, 1.0, 1.5, 2.0, 2.5, 0.75]
    msg.action = np.linspace(-1.0, 1.0, 18).tolist()
    return msg


def command_fields(msg: OscCommand) -> dict:
    return {
        "stamp": [msg.header.stamp.sec, msg.header.stamp.nanosec], "frame": msg.header.frame_id,
        "mode": msg.mode,
        "t": [msg.displacement.translation.x, msg.displacement.translation.y, msg.displacement.translation.z],
        "r": [msg.displacement.rotation.x, msg.displacement.rotation.y, msg.displacement.rotation.z,
              msg.displacement.rotation.w],
        "kp": list(map(float, msg.stiffness)), "zeta": list(map(float, msg.damping_ratio)),
        "action": list(map(float, msg.action)),
    }


def test_constants_and_fixed_sizes():
    assert (OscCommand.MODE_IK, OscCommand.MODE_OSC_PART, OscCommand.MODE_ADAPTIVE) == (0, 1, 2)
    msg = OscCommand()
    # Note: rosidl's Python setters do not check fixed array lengths (a 5-list is accepted and
    # serialized), so every node validates lengths itself before use.
    assert len(msg.stiffness) == 6 and len(msg.damping_ratio) == 6
    assert JointEffortCommand.STATUS_HOLD_TIMEOUT == 3
    assert "episode_id" in ResetEpisode.Response.get_fields_and_field_types()


@pytest.mark.parametrize("msg", [
    make_command(),
    JointEffortCommand(name=[f"panda_joint{i}" for i in range(1, 8)], effort=[0.5 * i for i in range(7)],
                       status=JointEffortCommand.STATUS_HOLD_INVALID),
    ExcavationMetrics(episode_id=7, particle_count=20000, particles_lifted=1234, excavated_volume=0.13,
                      dust=12.5, dust_paper=10.25),
    RewardTerms(names=["reward/lift", "penalty/dust"], values=[3.5, -1.25], total=2.25),
], ids=lambda m: type(m).__name__)
def test_cdr_round_trip(msg):
    data = serialize_message(msg)
    again = deserialize_message(data, type(msg))
    assert again == msg
    # Alignment padding in CDR is not initialized, so compare what the bytes decode to.
    assert deserialize_message(serialize_message(again), type(msg)) == msg


PUBLISHER = textwrap.dedent("""
    import sys, rclpy
    sys.path.insert(0, sys.argv[1])
    from test_msgs import make_command
    from regolith_msgs.msg import OscCommand
    rclpy.init()
    node = rclpy.create_node("osc_command_publisher")
    pub = node.create_publisher(OscCommand, "osc_command_roundtrip", 10)
    msg = make_command()
    timer = node.create_timer(0.05, lambda: pub.publish(msg))
    rclpy.spin(node)
""")

SUBSCRIBER = textwrap.dedent("""
    import json, sys, rclpy
    sys.path.insert(0, sys.argv[1])
    from rclpy.serialization import deserialize_message
    from test_msgs import command_fields
    from regolith_msgs.msg import OscCommand
    rclpy.init()
    node = rclpy.create_node("osc_command_subscriber")
    got = {}
    node.create_subscription(OscCommand, "osc_command_roundtrip", lambda m: got.setdefault("typed", m), 10)
    node.create_subscription(OscCommand, "osc_command_roundtrip", lambda b: got.setdefault("raw", b), 10,
                             raw=True)
    while len(got) < 2:
        rclpy.spin_once(node, timeout_sec=0.1)
    print(json.dumps({"typed": command_fields(got["typed"]),
                      "from_raw": command_fields(deserialize_message(got["raw"], OscCommand)),
                      "raw_hex": got["raw"].hex()}))
""")


def test_custom_message_between_processes(ros_env, processes, tmp_path):
    """A publisher process and a subscriber process exchange an OscCommand over Fast DDS."""
    tests_dir = os.path.dirname(__file__)
    processes.start([sys.executable, "-c", PUBLISHER, tests_dir], name="publisher", env=ros_env)
    result = subprocess.run([sys.executable, "-c", SUBSCRIBER, tests_dir], env=ros_env,
                            capture_output=True, text=True, timeout=40)
    assert result.returncode == 0, result.stderr
    received = json.loads(result.stdout.strip().splitlines()[-1])
    expected = command_fields(make_command())
    assert received["typed"] == expected
    # The serialized bytes as they came off the wire decode, here too, to the same values.
    assert received["from_raw"] == expected
    wire = bytes.fromhex(received["raw_hex"])
    assert len(wire) == len(serialize_message(make_command()))
    assert command_fields(deserialize_message(wire, OscCommand)) == expected
