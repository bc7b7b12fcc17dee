"""Stamps as integer nanoseconds: exact keys for matching messages of one instant (floats of seconds
would not be), the unit every node computes in."""

from __future__ import annotations

from builtin_interfaces.msg import Time

NS_PER_S = 1_000_000_000


def stamp_to_ns(stamp) -> int:
    """builtin_interfaces/Time (or anything with sec and nanosec) -> nanoseconds."""
    return stamp.sec * NS_PER_S + stamp.nanosec


def ns_to_stamp(t_ns: int) -> Time:
    """Nanoseconds (>= 0) -> builtin_interfaces/Time, as rclpy.time.Time(nanoseconds=t_ns).to_msg()."""
    t_ns = int(t_ns)
    if t_ns < 0:
        raise ValueError(f"a stamp cannot be negative, got {t_ns} ns")
    sec, nanosec = divmod(t_ns, NS_PER_S)
    return Time(sec=sec, nanosec=nanosec)
