"""The controller's lockstep gate: which joint state waits for which command (no ROS, no clock of
its own: stamps are integer nanoseconds, `now` is the caller's monotonic wall time in seconds).

With command_lockstep, a joint state stamped on a control tick (a multiple of period_ns) is held
(`pending`) until the command stamped with it has been applied, so the policy acts on the state at t
and its command takes effect at exactly t. Meanwhile:
- later joint states queue behind it, in order (topics are not ordered with each other, e.g. when a
  bag is replayed); more than max_queued and the held one is answered anyway;
- a command for a state not yet seen is kept (`early`, the newest 8) until that state comes;
- a command for a stamp already applied (the policy's answer to a resent ee_pose) is a duplicate;
- a command stamped before the current episode began (episode_started: the simulator's /episode,
  or a mounted tool where no /episode comes) answers the previous episode: stale;
- every resend_period the held state's ee_pose goes out again (a reader matched late at start-up
  would otherwise never get it), and after wait_timeout the state is answered without its command
  (a miss).
Without command_lockstep nothing waits: every state is answered at once and every command applied.

The node owns the messages and the controller; it asks the gate and does what it answers.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
from typing import Any

import numpy as np


class Verdict(enum.Enum):
    """What to do with a command."""

    APPLY = "apply"
    STALE = "stale"  # answers the episode before the current one: dropped
    DUPLICATE = "duplicate"  # its stamp was applied already: ignored
    EARLY = "early"  # its state has not come yet: kept for it


@dataclasses.dataclass
class Pending:
    """A joint state held for its command."""

    state: Any
    t_ns: int
    q: np.ndarray
    qd: np.ndarray
    deadline: float  # wall s: answered without its command after this
    next_resend: float  # wall s: its ee_pose goes out again after this


class LockstepGate:
    def __init__(self, enabled: bool, period_ns: int, wait_timeout: float, resend_period: float,
                 max_queued: int = 50, early_kept: int = 8, applied_kept: int = 64):
        self.enabled = bool(enabled)
        self.period_ns = int(period_ns)
        self.wait_timeout = float(wait_timeout)
        self.resend_period = float(resend_period)
        self.max_queued = int(max_queued)
        self.early_kept = int(early_kept)
        self.pending: Pending | None = None
        self.queued: collections.deque = collections.deque()  # states behind the pending one
        self._applied: collections.deque[int] = collections.deque(maxlen=applied_kept)
        self._early: dict[int, Any] = {}
        self.episode_stamp_ns: int | None = None  # when the current episode started
        self.missed = self.resent = self.duplicates = self.stale = 0

    @property
    def timer_period(self) -> float:
        """How often the caller should call tick(): a tenth of the shorter of the two periods it serves
        (1 s and 10 s by default), within 5..100 ms: each tick costs the executor a wait cycle, and at
        100 Hz those took about a fifth of the node's CPU in the graph (988 -> 759 ms per 5 s)."""
        return float(np.clip(min(self.wait_timeout, self.resend_period) / 10, 0.005, 0.1))

    # ------------------------------------------------------------------------------ joint states
    def queue(self, state) -> bool:
        """A state arrived while one is held: queued behind it. True: too many queued, the held one
        must be answered now."""
        self.queued.append(state)
        return len(self.queued) > self.max_queued

    def next_queued(self):
        """The next queued state to handle, or None (none queued, or one is held again)."""
        if self.pending is None and self.queued:
            return self.queued.popleft()
        return None

    def time_went_back(self, t_ns: int) -> None:
        """A state older than the last one (a restarted simulator, a replay): the stamps seen so far
        are another run's."""
        self._applied.clear()
        self._early.clear()
        if self.episode_stamp_ns is not None and t_ns < self.episode_stamp_ns:
            self.episode_stamp_ns = None

    def waits_for_command(self, t_ns: int) -> bool:
        """Whether the state at t_ns is held for its command: lockstep, a control tick, not applied yet."""
        return self.enabled and t_ns % self.period_ns == 0 and t_ns not in self._applied

    def hold(self, state, t_ns: int, q, qd, now: float):
        """Hold the state at t_ns. Returns the command that came early for it (apply it now), or None."""
        self.pending = Pending(state, t_ns, q, qd, now + self.wait_timeout, now + self.resend_period)
        return self._early.pop(t_ns, None)

    def release(self) -> Pending | None:
        """The held state, to be answered now (None if none is held)."""
        pending, self.pending = self.pending, None
        return pending

    def is_pending(self, t_ns: int) -> bool:
        return self.pending is not None and self.pending.t_ns == t_ns

    # ------------------------------------------------------------------------------ commands
    def is_stale(self, t_ns: int) -> bool:
        """Lockstep: stamped before the current episode began."""
        return self.enabled and self.episode_stamp_ns is not None and t_ns < self.episode_stamp_ns

    def classify(self, t_ns: int, command, last_state_ns: int | None) -> Verdict:
        """What to do with a command stamped t_ns (an EARLY one is kept, and comes back from hold())."""
        if self.is_stale(t_ns):
            self.stale += 1
            return Verdict.STALE
        if self.enabled and t_ns in self._applied:
            self.duplicates += 1
            return Verdict.DUPLICATE
        if self.enabled and last_state_ns is not None and t_ns > last_state_ns and not self.is_pending(t_ns):
            self._early[t_ns] = command
            for old in sorted(self._early)[:-self.early_kept]:
                del self._early[old]
            return Verdict.EARLY
        return Verdict.APPLY

    def applied(self, t_ns: int) -> bool:
        """The command stamped t_ns was handled (valid or not). True: the state it answers is held,
        release and answer it now."""
        self._applied.append(t_ns)
        return self.is_pending(t_ns)

    def episode_started(self, start_ns: int) -> None:
        """An episode begins at start_ns: the commands kept for states before it answer the previous
        episode (stale, never applied), and stamps applied at or after it are another run's (a
        restarted simulator announces stamps it used before): forgotten, so its states wait again."""
        self.episode_stamp_ns = start_ns = int(start_ns)
        for old in [t for t in self._early if t < start_ns]:
            del self._early[old]
        kept = [t for t in self._applied if t < start_ns]
        self._applied.clear()
        self._applied.extend(kept)

    # ------------------------------------------------------------------------------ timer
    def tick(self, now: float) -> tuple[bool, bool]:
        """(resend the held state's ee_pose now, answer it now without its command: a miss)."""
        pending = self.pending
        if pending is None:
            return False, False
        resend = pending.next_resend < now <= pending.deadline
        if resend:
            pending.next_resend = now + self.resend_period
            self.resent += 1
        timed_out = now > pending.deadline
        if timed_out:
            self.missed += 1
        return resend, timed_out
