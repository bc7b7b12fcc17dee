"""The graph's QoS profiles, one definition each (docs/interfaces.md's QoS column; TOPIC_QOS maps
every topic of that table onto its writers' profile, and a test keeps the two equal). All reliable: a lockstep
graph waits for every message, so none may be dropped."""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _reliable(depth: int, latched: bool = False) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


# 250 Hz streams answered one for one (joint states, effort commands, the tool pose): room for a
# second of them while a reader is busy.
STATE_QOS = _reliable(50)
# what reads the 50 Hz commands (the controller's osc_command reader; writers keep STATE_QOS's 50)
COMMAND_QOS = _reliable(10)
# depth images and their camera info (large messages: a few)
IMAGE_QOS = _reliable(5)
# the particle cloud (the largest message: the newest two)
CLOUD_QOS = _reliable(2)
# what describes the current episode (its start, tool, terrain): a late reader still gets the last one
LATCHED_QOS = _reliable(1, latched=True)

TOPIC_QOS = {
    "/clock": STATE_QOS,
    "/joint_states": STATE_QOS,
    "/external_joint_torques": STATE_QOS,
    "/joint_effort_command": STATE_QOS,
    "/osc_command": STATE_QOS,
    "/ee_pose": STATE_QOS,
    "/camera_<name>/depth/image_raw": IMAGE_QOS,
    "/camera_<name>/depth/camera_info": IMAGE_QOS,
    "/tool/geometry": LATCHED_QOS,
    "/episode": LATCHED_QOS,
    "/terrain": LATCHED_QOS,
    "/regolith/points": CLOUD_QOS,
    "/tool/wrench": STATE_QOS,
    "/reward_terms": STATE_QOS,
    "/regolith/metrics": STATE_QOS,
    "/diagnostics": STATE_QOS,
}


def describe(profile: QoSProfile) -> str:
    """The profile as docs/interfaces.md writes it: 'reliable, keep last 50' or 'reliable, transient local'."""
    words = [profile.reliability.name.lower().replace("_", " ")]
    if profile.durability == DurabilityPolicy.TRANSIENT_LOCAL:
        words.append("transient local")
    else:
        words.append(f"keep last {profile.depth}")
    return ", ".join(words)
