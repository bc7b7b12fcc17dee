"""The robot side's effort-command watchdog: which joint torques a free-running robot applies.

A real arm's driver stops on communication loss; so does the simulator. An effort command is applied
only while it is fresh, by both clocks:
- by its stamp: the state it answers is at most `timeout` older than the state being stepped (robot
  time), and not newer (a command answers a state already published; one stamped ahead of the
  robot's time comes from a clock that is not the robot's);
- by its arrival: it came at most `timeout` wall seconds ago (robot time can run slower or faster
  than the wall clock, real_time_factor, and a stalled stepping loop leaves stamps young).
Otherwise the robot holds safely: the hold the caller passes, the one lockstep uses for a missed
command (damping, gravity held). Starting and ending a hold is a Transition, once each, for the log
and the robot's status; the first fresh command after a hold hands control back. An episode's start
holds until its first command without a Transition, unless that takes longer than the timeout.

Pure logic, no ROS: the simulator node feeds it commands and asks it once per physics step.
"""

from __future__ import annotations

import dataclasses

import numpy as np

STAMP_TOLERANCE = 1e-6  # s: a command stamped this little ahead of the state still answers it (rounding)


@dataclasses.dataclass(frozen=True)
class Transition:
    """The watchdog started (holding=True) or ended a hold, at robot time `time` (s)."""

    holding: bool
    time: float
    message: str


class EffortWatchdog:
    """See the module docstring. `timeout` (s, > 0) applies to both clocks."""

    def __init__(self, timeout: float):
        if not timeout > 0:
            raise ValueError(f"effort watchdog timeout must be > 0 s, got {timeout}")
        self.timeout = float(timeout)
        self.holds = 0  # holds started since construction
        self.held_steps = 0  # physics steps held since construction
        self.reset(0.0)

    def reset(self, start: float) -> None:
        """A new episode starting at robot time `start` (s): the old episode's command is forgotten and
        commands stamped before `start` are ignored, so the robot holds until one answers this episode."""
        self._tau: np.ndarray | None = None
        self._stamp: float | None = None
        self._wall: float | None = None
        self._start = float(start)
        self._seen = False  # a command answered this episode
        self._holding = True
        self._hold_started: float | None = None  # robot time of the current hold (None: none reported)
        self._hold_steps = 0
        self.reason = "no effort command yet"

    # ------------------------------------------------------------------------------ input
    def receive(self, tau: np.ndarray, stamp: float, wall: float) -> bool:
        """A command `tau` (7 finite values, checked by the caller) answering the state stamped `stamp`
        (robot time, s), received at wall time `wall` (s, monotonic). False: ignored (it answers an
        earlier episode, or is older than the command held)."""
        if stamp < self._start - STAMP_TOLERANCE or (self._stamp is not None and stamp < self._stamp):
            return False
        self._tau, self._stamp, self._wall = np.array(tau, dtype=float), float(stamp), float(wall)
        self._seen = True
        return True

    # ------------------------------------------------------------------------------ per step
    @property
    def holding(self) -> bool:
        return self._holding

    @property
    def reported(self) -> bool:
        """Holding for a reason reported (a Transition), not just waiting for an episode's first command."""
        return self._holding and self._hold_started is not None

    def select(self, now: float, wall: float, hold: np.ndarray) -> tuple[np.ndarray, Transition | None]:
        """The torque to apply at the physics step from robot time `now` (s), wall time `wall` (s): the
        latest command if fresh, else `hold`; and the Transition, if this step starts or ends a hold."""
        stale = self.staleness(now, wall)
        if stale is None:
            return self._tau, self._update(False, now, "")
        return hold, self._update(True, now, stale)

    def staleness(self, now: float, wall: float) -> str | None:
        """Why the latest command may not be applied at robot time `now`, wall time `wall`; None if it may."""
        if self._tau is None:
            return "no effort command yet" if self._start == 0.0 else "no effort command for this episode yet"
        age = now - self._stamp
        if age < -STAMP_TOLERANCE:
            return (f"the latest effort command is stamped {self._stamp:.3f} s, ahead of the robot's time "
                    f"{now:.3f} s")
        if age > self.timeout:
            return (f"the latest effort command answers the state of {self._stamp:.3f} s, {age:.3f} s ago "
                    f"(effort_timeout {self.timeout} s)")
        waited = wall - self._wall
        if waited > self.timeout:
            return f"no effort command for {waited:.3f} s of wall time (effort_timeout {self.timeout} s)"
        return None

    def missed(self, now: float, reason: str) -> Transition | None:
        """Lockstep: the command for the state at `now` did not come; the caller holds."""
        return self._update(True, now, reason)

    def applied(self, now: float) -> Transition | None:
        """Lockstep: the command for the state at `now` came and is applied."""
        self._seen = True
        return self._update(False, now, "")

    def _update(self, holding: bool, now: float, reason: str) -> Transition | None:
        if holding:
            self.held_steps += 1
            self._hold_steps += 1
            self.reason = reason
            # (an episode's start waits for the first command quietly, unless it waits longer than a timeout)
            waiting = not self._seen and now - self._start <= self.timeout
            if self._hold_started is None and not waiting:
                self._holding, self._hold_started = True, now
                self.holds += 1
                return Transition(True, now, f"holding (damping, gravity held): {reason}")
            self._holding = True
            return None
        self._holding = False
        self.reason = ""
        if self._hold_started is None:
            self._hold_steps = 0
            return None
        held, steps = now - self._hold_started, self._hold_steps
        self._hold_started, self._hold_steps = None, 0
        return Transition(False, now, f"effort commands resumed after {held:.3f} s ({steps} steps) of hold: "
                                      f"applying them again")
