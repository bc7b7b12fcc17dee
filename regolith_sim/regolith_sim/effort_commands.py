"""The simulator's book of effort commands: which joint torques the robot applies at each physics step.

Pure logic, no ROS: the simulator node feeds it the commands it receives and asks it, on the
stepping thread, for the torque answering each state it published (receive() from any thread, or
from the stepping thread itself through command_for's `take`).

- lockstep: the command for the state stamped t is the one stamped t (answers are kept by stamp;
  taking one drops those older). The stepping thread waits for it up to `command_timeout` wall
  seconds; one that does not come is counted as missed and answered with the safe hold. A reset
  (a new episode) ends a pending wait: the caller starts over from the new episode's state.
- free_running: the latest command while it is fresh, else the hold (regolith_sim.effort_watchdog).
Holds start and end as a Transition (once each), for the log and the robot's status, in both modes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from regolith_sim.effort_watchdog import EffortWatchdog, Transition

MODES = ("lockstep", "free_running")


class EffortCommands:
    """See the module docstring. `wall` is the monotonic wall clock (s), replaceable in tests."""

    def __init__(self, mode: str, joint_names, command_timeout: float, effort_timeout: float,
                 wall: Callable[[], float] = time.monotonic):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode, self.joint_names = mode, list(joint_names)
        self.command_timeout, self.effort_timeout = command_timeout, effort_timeout  # as given (logged)
        self.wall = wall
        self.watchdog = EffortWatchdog(effort_timeout if mode == "free_running" else command_timeout)
        self._lock = threading.Condition()
        self._answers: dict[int, np.ndarray] = {}  # lockstep: stamp (ns) of the state answered -> torques
        self.generation = 0  # bumped by each reset: a wait for a command of the old episode gives up
        self.missed = 0  # lockstep: commands that did not come within command_timeout
        self.rejected = 0  # invalid commands

    # ------------------------------------------------------------------------------ input (any thread)
    def receive(self, names, effort, stamp_ns: int) -> str | None:
        """A command answering the state stamped stamp_ns; None if taken, else why it was rejected
        (counted): joint names other than the robot's, or not 7 finite torques."""
        try:
            if list(names) != self.joint_names:
                raise ValueError(f"joint names {list(names)} != {self.joint_names}")
            tau = np.asarray(effort, dtype=float)
            if tau.shape != (7,) or not np.all(np.isfinite(tau)):
                raise ValueError(f"effort must be 7 finite values, got {list(effort)}")
        except ValueError as err:
            self.rejected += 1
            return f"rejected effort command #{self.rejected}: {err}"
        with self._lock:
            if self.mode == "lockstep":
                self._answers[int(stamp_ns)] = tau
            else:  # (its arrival is when the stepping thread takes it, at most one physics step late;
                # after a stalled step a dead controller's last command counts as that fresh)
                self.watchdog.receive(tau, stamp_ns * 1e-9, self.wall())
            self._lock.notify_all()
        return None

    def reset(self, start_ns: int) -> None:
        """A new episode starting at start_ns: the old one's commands go, and a pending wait ends."""
        with self._lock:
            self._answers.clear()
            self.generation += 1
            self.watchdog.reset(start_ns * 1e-9)
            self._lock.notify_all()

    # ------------------------------------------------------------------------------ per step (stepping thread)
    def command_for(self, t_ns: int, generation: int, hold: Callable[[], np.ndarray],
                    stopping: Callable[[], bool], take: Callable[[float], int] | None = None,
                    ) -> tuple[np.ndarray | None, Transition | None]:
        """The torques answering the state stamped t_ns (None if a reset came since `generation` was
        read), and the hold's Transition if this step starts or ends one. `hold()` gives the safe hold;
        while `stopping()` a lockstep wait ends with the hold and counts no miss. take(timeout): the
        caller's own input (e.g. regolith_ros.polled), which hands what came to receive(), waiting up
        to timeout s for something; None: receive() is called by other threads, and this waits."""
        if self.mode == "free_running":
            if take is not None:
                take(0.0)
            with self._lock:
                return self.watchdog.select(t_ns * 1e-9, self.wall(), hold())
        deadline = self.wall() + self.command_timeout
        while True:
            with self._lock:
                if t_ns in self._answers:
                    tau = self._answers.pop(t_ns)
                    for stale in [k for k in self._answers if k < t_ns]:
                        del self._answers[stale]
                    return tau, self.watchdog.applied(t_ns * 1e-9)
                if self.generation != generation:
                    return None, None
                if stopping():
                    return hold(), None
                remaining = deadline - self.wall()
                if remaining <= 0:
                    self.missed += 1
                    return hold(), self.watchdog.missed(t_ns * 1e-9, f"no effort command for t={t_ns * 1e-9:.3f} s "
                                                                     f"within command_timeout {self.command_timeout} s")
                if take is None:
                    self._lock.wait(min(remaining, 0.1))  # (a bounded wait: stopping() is polled)
                    continue
            take(min(remaining, 0.1))  # outside the lock: a reset may come meanwhile

    def pending(self) -> list[int]:
        """Lockstep: the stamps (ns) of the answers kept, oldest first."""
        with self._lock:
            return sorted(self._answers)

    # ------------------------------------------------------------------------------ status
    def status(self) -> tuple[bool, str, dict[str, str]]:
        """The robot's status: (warn: holding for a reported reason, message, values) for diagnostics;
        an episode's quiet wait for its first command is no warning."""
        dog = self.watchdog
        message = f"holding: {dog.reason}" if dog.holding else "applying effort commands"
        timeout = ("effort_timeout", self.effort_timeout) if self.mode == "free_running" else \
            ("command_timeout", self.command_timeout)
        values = {"mode": self.mode, "holding": dog.holding, "holds": dog.holds, "held_steps": dog.held_steps,
                  timeout[0]: timeout[1], "missed_commands": self.missed, "rejected_commands": self.rejected}
        return dog.reported, message, {k: str(v).lower() if isinstance(v, bool) else str(v) for k, v in values.items()}
