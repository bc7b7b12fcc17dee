"""Which /episode announcements (regolith_msgs/Episode) a node takes, and which it rejects as garbage.

An announcement starts a fresh controller, resets the agent and drops the camera's clouds, so a bad
one costs the robot: a start far in the future would make the lockstep controller drop every command
as stale until then (the arm held). The simulator publishes an episode's announcement just before
its first state, one control period after the previous episode's last, so a genuine start is never
much later than the node's newest sim time. Rejected:

- a malformed stamp (builtin_interfaces/Time: sec >= 0 under sim time, nanosec < 1e9);
- a start more than `max_lead_ns` after the node's newest time: the largest joint-state stamp it has
  taken since the last announcement it took, or its clock's now when larger (`now_ns`: under
  use_sim_time the newest /clock; after a stall rclpy's executor takes the /clock subscription, which
  keeps only the newest message and is older than the node's own, before the /episode, while the
  states queued behind it come after: without the clock a stall longer than the lead would reject a
  genuine episode; a node on the wall clock, hardware's, passes none: `sim_now_ns`). A garbage
  state can only loosen the check, never make a genuine one fail it.

Time going back is not garbage: a restarted simulator starts again at 0, and announces the same
episode id and start as the run before it, so a repeat is taken too (the price: a latched
announcement delivered again, after its reader re-matched, resets the node again). A node that has
seen no state yet (it joined late, the latched announcement comes first) takes any well-formed start.
Pure logic over duck-typed messages (header.stamp, episode_id): tests need no ROS.
"""

from __future__ import annotations

from regolith_ros.stamps import NS_PER_S

MAX_LEAD_NS = NS_PER_S  # 1 s: 50 control periods, where the simulator's lead is one


def sim_now_ns(clock) -> int | None:
    """A node's clock's now (ns) while it runs on sim time (use_sim_time: /clock), else None."""
    return clock.now().nanoseconds if getattr(clock, "ros_time_is_active", False) else None


def checked_stamp_ns(stamp) -> int:
    """builtin_interfaces/Time -> ns, or ValueError if it is not a valid time (negative, nanosec
    out of range)."""
    if stamp.sec < 0 or not 0 <= stamp.nanosec < NS_PER_S:
        raise ValueError(f"malformed stamp sec={stamp.sec} nanosec={stamp.nanosec}")
    return stamp.sec * NS_PER_S + stamp.nanosec


class EpisodeAnnouncements:
    """See the module docstring: feed it every joint state's stamp (state) and every /episode (take)."""

    def __init__(self, max_lead_ns: int = MAX_LEAD_NS):
        if max_lead_ns <= 0:
            raise ValueError(f"max_lead_ns must be > 0, got {max_lead_ns}")
        self.max_lead_ns = int(max_lead_ns)
        self.newest_state_ns: int | None = None  # since the last start taken (which it starts at)
        self.rejected = 0

    def state(self, t_ns: int) -> None:
        newest = self.newest_state_ns
        self.newest_state_ns = int(t_ns) if newest is None else max(newest, int(t_ns))

    def take(self, msg, now_ns: int | None = None) -> int:
        """The start (ns) of the episode msg announces, or ValueError (counted in `rejected`) if it
        is garbage: the caller logs it and changes nothing. now_ns: the node's clock (see above)."""
        try:
            start = checked_stamp_ns(msg.header.stamp)
            newest = self.newest_state_ns
            if now_ns is not None and newest is not None:
                newest = max(newest, int(now_ns))
            if newest is not None and start - newest > self.max_lead_ns:
                raise ValueError(f"starts at t={start * 1e-9:.3f} s, {(start - newest) * 1e-9:.3f} s after the newest "
                                 f"joint state or clock (at most {self.max_lead_ns * 1e-9:.3f} s): "
                                 "not this run's next episode")
        except ValueError as err:
            self.rejected += 1
            raise ValueError(f"episode {msg.episode_id} rejected (#{self.rejected}): {err}") from None
        self.newest_state_ns = start  # (a restarted simulator's time goes back: measured from here on)
        return start
