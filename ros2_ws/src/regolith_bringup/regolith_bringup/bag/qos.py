"""QoS profiles as rosbag2 stores them (Jazzy, metadata version 9).

A profile is a plain dict with the keys of rosbag2's YAML encoding, in its order::

    history, depth, reliability, durability, deadline, lifespan, liveliness,
    liveliness_lease_duration, avoid_ros_namespace_conventions

Policies are the rmw strings in version 9 ('keep_last', 'reliable', 'transient_local', ...);
older bags (version <= 8) store the rmw enum integers, which profile_from_stored() accepts too.
Durations are {'sec': int, 'nsec': int}; "infinite" is RMW_DURATION_INFINITE. The rclpy
conversions import rclpy lazily so this module stays importable without ROS.
"""

from __future__ import annotations

from typing import Any, Dict, List

from . import yamlfmt

INFINITE_NS = 0x7FFFFFFFFFFFFFFF  # RMW_DURATION_INFINITE
INFINITE = {'sec': INFINITE_NS // 1_000_000_000, 'nsec': INFINITE_NS % 1_000_000_000}
# Foxy-era "infinite" values that rosbag2 maps back to RMW_DURATION_INFINITE on read.
_FOXY_INFINITES = {(0x7FFFFFFF, 0xFFFFFFFF), (0x7FFFFFFF, 0x7FFFFFFF),
                   (INFINITE_NS // 1_000_000_000, INFINITE_NS % 1_000_000_000)}

# rmw enum value -> rmw string (rmw/qos_string_conversions.c); 'unknown' as rosbag2 writes it.
HISTORY = {0: 'system_default', 1: 'keep_last', 2: 'keep_all', 3: 'unknown'}
RELIABILITY = {0: 'system_default', 1: 'reliable', 2: 'best_effort', 3: 'unknown',
               4: 'best_available'}
DURABILITY = {0: 'system_default', 1: 'transient_local', 2: 'volatile', 3: 'unknown',
              4: 'best_available'}
LIVELINESS = {0: 'system_default', 1: 'automatic', 2: 'manual_by_node', 3: 'manual_by_topic',
              4: 'unknown', 5: 'best_available'}
_POLICIES = {'history': HISTORY, 'reliability': RELIABILITY, 'durability': DURABILITY,
             'liveliness': LIVELINESS}
_DURATIONS = ('deadline', 'lifespan', 'liveliness_lease_duration')
KEYS = ('history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
        'liveliness_lease_duration', 'avoid_ros_namespace_conventions')


def duration_dict(nanoseconds: int) -> Dict[str, int]:
    if nanoseconds >= INFINITE_NS:
        return dict(INFINITE)
    return {'sec': nanoseconds // 1_000_000_000, 'nsec': nanoseconds % 1_000_000_000}


def duration_ns(value: Dict[str, int]) -> int:
    sec, nsec = int(value['sec']), int(value['nsec'])
    if (sec, nsec) in _FOXY_INFINITES:
        return INFINITE_NS
    return sec * 1_000_000_000 + nsec


def make_profile(history='keep_last', depth=10, reliability='reliable', durability='volatile',
                 deadline_ns=INFINITE_NS, lifespan_ns=INFINITE_NS, liveliness='automatic',
                 liveliness_lease_duration_ns=INFINITE_NS,
                 avoid_ros_namespace_conventions=False) -> Dict[str, Any]:
    """A version-9 profile dict (defaults: rclcpp's default publisher QoS, keep last 10)."""
    return {
        'history': history, 'depth': int(depth), 'reliability': reliability,
        'durability': durability, 'deadline': duration_dict(deadline_ns),
        'lifespan': duration_dict(lifespan_ns), 'liveliness': liveliness,
        'liveliness_lease_duration': duration_dict(liveliness_lease_duration_ns),
        'avoid_ros_namespace_conventions': bool(avoid_ros_namespace_conventions),
    }


def _policy_str(kind: str, value) -> str:
    table = _POLICIES[kind]
    if isinstance(value, str):
        if value not in table.values():
            raise ValueError(f"invalid {kind} policy '{value}' (one of {sorted(table.values())})")
        return value
    return table.get(int(value), 'unknown')


def profile_from_stored(stored: Dict[str, Any]) -> Dict[str, Any]:
    """Normalize a profile read from a bag (v9 strings or v<=8 integers) to a v9 dict."""
    try:
        out = {
            'history': _policy_str('history', stored['history']),
            'depth': int(stored.get('depth', 0)),
            'reliability': _policy_str('reliability', stored['reliability']),
            'durability': _policy_str('durability', stored['durability']),
            'liveliness': _policy_str('liveliness', stored['liveliness']),
            'avoid_ros_namespace_conventions': bool(
                stored.get('avoid_ros_namespace_conventions', False)),
        }
        for key in _DURATIONS:
            out[key] = duration_dict(duration_ns(stored.get(key, INFINITE)))
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f'invalid QoS profile {stored!r}: {e}') from None
    return {k: out[k] for k in KEYS}


def profiles_to_channel_metadata(profiles: List[Dict[str, Any]]) -> str:
    """The `offered_qos_profiles` MCAP channel metadata string (YAML::Dump of the sequence)."""
    return yamlfmt.dump_document([{k: p[k] for k in KEYS} for p in profiles])


def profiles_from_channel_metadata(text: str, version: int = 9) -> List[Dict[str, Any]]:
    import yaml
    if not text or not text.strip():
        return []
    loaded = yaml.safe_load(text)
    if not isinstance(loaded, list):
        raise ValueError('offered_qos_profiles is not a YAML sequence')
    return [profile_from_stored(p) for p in loaded]


# --- rclpy conversions (lazy imports) ---------------------------------------------------------

def profile_from_rclpy(qos) -> Dict[str, Any]:
    """v9 dict from an rclpy QoSProfile (e.g. TopicEndpointInfo.qos_profile of a publisher)."""
    def ns(d):
        return int(getattr(d, 'nanoseconds', d))
    return make_profile(
        history=HISTORY.get(int(qos.history), 'unknown'), depth=int(qos.depth),
        reliability=RELIABILITY.get(int(qos.reliability), 'unknown'),
        durability=DURABILITY.get(int(qos.durability), 'unknown'),
        deadline_ns=ns(qos.deadline), lifespan_ns=ns(qos.lifespan),
        liveliness=LIVELINESS.get(int(qos.liveliness), 'unknown'),
        liveliness_lease_duration_ns=ns(qos.liveliness_lease_duration),
        avoid_ros_namespace_conventions=qos.avoid_ros_namespace_conventions)


def _enum_from_str(enum_cls, table, value: str, fallback):
    for number, name in table.items():
        if name == value:
            try:
                return enum_cls(number)
            except ValueError:
                break
    return fallback


def profile_to_rclpy(profile: Dict[str, Any], *, min_depth: int = 1):
    """rclpy QoSProfile from a v9 dict. 'unknown' / 'system_default' history becomes keep_last,
    and a depth below min_depth is raised to it (history does not affect QoS compatibility)."""
    from rclpy.duration import Duration
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, LivelinessPolicy, QoSProfile, ReliabilityPolicy
    p = profile_from_stored(profile)
    history = HistoryPolicy.KEEP_ALL if p['history'] == 'keep_all' else HistoryPolicy.KEEP_LAST
    reliability = _enum_from_str(ReliabilityPolicy, RELIABILITY, p['reliability'],
                                 ReliabilityPolicy.RELIABLE)
    durability = _enum_from_str(DurabilityPolicy, DURABILITY, p['durability'],
                                DurabilityPolicy.VOLATILE)
    liveliness = _enum_from_str(LivelinessPolicy, LIVELINESS, p['liveliness'],
                                LivelinessPolicy.AUTOMATIC)
    if reliability == ReliabilityPolicy.UNKNOWN:
        reliability = ReliabilityPolicy.RELIABLE
    if durability == DurabilityPolicy.UNKNOWN:
        durability = DurabilityPolicy.VOLATILE
    if liveliness == LivelinessPolicy.UNKNOWN:
        liveliness = LivelinessPolicy.AUTOMATIC
    kwargs = dict(history=history, depth=max(int(p['depth']), min_depth), reliability=reliability,
                  durability=durability, liveliness=liveliness,
                  avoid_ros_namespace_conventions=p['avoid_ros_namespace_conventions'])
    for key in _DURATIONS:
        value = duration_ns(p[key])
        if value < INFINITE_NS:  # leave infinite durations at rclpy's "unspecified" default
            kwargs[key] = Duration(nanoseconds=value)
    return QoSProfile(**kwargs)
