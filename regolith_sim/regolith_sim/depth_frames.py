"""The depth camera's frame schedule, without ROS or threads: which joint state gets a frame, which
particle cloud that frame shows, how long it may wait for that cloud, and when the newest frame goes
out again. The depth camera node feeds it its inputs (under its lock) and renders what it says.

A frame is due for every joint state whose stamp reaches the next multiple of the period (period 0:
every state); a due state not rendered yet is replaced by the next due one (counted as skipped), as a
real camera drops frames when it falls behind. The frame shows the newest cloud not newer than its
state; that cloud is known once one stamped with the state or later has come (one publisher, in stamp
order), and with cloud_wait > 0 the frame waits up to that long for it, so that a lockstep frame is the
same whichever arrives first. Time going back (a restart, a replay) starts the schedule over; a new
episode drops the older clouds and gets a frame at its first state. When no joint state has come for
resend_period seconds, the newest frame is due again, unchanged.
"""

from __future__ import annotations

import collections
import time
from typing import Any, Callable, Optional, Tuple

CLOUD_HISTORY = 16  # clouds kept to find the one that matches a joint state's stamp


class FrameSchedule:
    def __init__(self, rate: float, *, cloud_wait: float = 0.0, resend_period: float = 0.0,
                 history: int = CLOUD_HISTORY, clock: Callable[[], float] = time.monotonic):
        self.period_ns = round(1e9 / rate) if rate > 0 else 0
        self.cloud_wait, self.resend_period, self.clock = cloud_wait, resend_period, clock
        self._clouds: collections.deque = collections.deque(maxlen=history)  # (stamp ns, points)
        self.pending: Optional[Tuple[int, Any]] = None  # (stamp ns, the state's data) of the newest due state
        self.last_frame: Any = None  # the newest published frame, for a resend
        self._next_ns: Optional[int] = None
        self._last_state_ns: Optional[int] = None
        self._last_state_wall = clock()
        self.frames = self.skipped = self.resent = self.missing_clouds = 0

    # ------------------------------------------------------------------------------ input
    def state(self, t_ns: int, data: Any) -> bool:
        """A (valid) joint state stamped t_ns; True if a frame is due for it (it is now pending)."""
        self._last_state_wall = self.clock()
        if self._last_state_ns is not None and t_ns < self._last_state_ns:
            self._next_ns = None  # time went back: a restarted simulator or a replay, start over
        self._last_state_ns = t_ns
        if self._next_ns is not None and t_ns < self._next_ns:
            return False
        self._next_ns = t_ns + 1 if self.period_ns == 0 else (t_ns // self.period_ns + 1) * self.period_ns
        if self.pending is not None:
            self.skipped += 1
        self.pending = (t_ns, data)
        return True

    def cloud(self, t_ns: int, points: Any) -> None:
        if self._clouds and t_ns < self._clouds[-1][0]:
            self._clouds.clear()  # time went back: the old clouds belong to another run (a restart)
        self._clouds.append((t_ns, points))

    def episode(self, start_ns: int) -> None:
        """A new episode from start_ns (announced before its first state): the earlier episodes'
        clouds are dropped, and its first state gets a frame, then every period."""
        kept = [cloud for cloud in self._clouds if cloud[0] >= start_ns]
        self._clouds.clear()
        self._clouds.extend(kept)
        if self._last_state_ns is None or self._last_state_ns < start_ns:  # (none of its states yet)
            self._next_ns = start_ns

    # ------------------------------------------------------------------------------ rendering
    def take(self) -> Optional[Tuple[int, Any]]:
        """The pending (stamp ns, data), now no longer pending."""
        pending, self.pending = self.pending, None
        return pending

    def cloud_known(self, t_ns: int) -> bool:
        return bool(self._clouds) and self._clouds[-1][0] >= t_ns

    def cloud_for(self, t_ns: int) -> Any:
        """The newest cloud not newer than t_ns (None: none yet)."""
        for stamp, points in reversed(self._clouds):
            if stamp <= t_ns:
                return points
        return None

    def wait_left(self, t_ns: int, since: float) -> float:
        """Seconds the frame of the state at t_ns, taken at `since` (clock), may still wait for its
        cloud; 0: render it now."""
        if self.cloud_wait <= 0 or self.cloud_known(t_ns):
            return 0.0
        return max(since + self.cloud_wait - self.clock(), 0.0)

    def missing(self, t_ns: int) -> bool:
        """After the wait: True (and counted) if the frame's cloud is still not known."""
        if self.cloud_wait > 0 and not self.cloud_known(t_ns):
            self.missing_clouds += 1
            return True
        return False

    def published(self, frame: Any) -> int:
        """A frame went out (kept for a resend); the number of frames so far."""
        self.last_frame = frame
        self.frames += 1
        return self.frames

    def resend_due(self) -> bool:
        return (self.resend_period > 0 and self.last_frame is not None
                and self.clock() - self._last_state_wall > self.resend_period)

    def was_resent(self) -> None:
        """The newest frame went out again: the next resend one resend_period later."""
        self.resent += 1
        self._last_state_wall = self.clock()
