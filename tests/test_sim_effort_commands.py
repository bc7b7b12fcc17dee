"""The simulator's effort-command book (regolith_sim.effort_commands) without DDS: lockstep's answers by
stamp and its waits (real threads, short timeouts), free running's watchdog (a fake wall clock)."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from regolith_sim.effort_commands import EffortCommands

NAMES = [f"panda_joint{i}" for i in range(1, 8)]
HOLD = np.full(7, -1.0)
MS = 1_000_000  # ns


def lockstep(timeout=0.05):
    return EffortCommands("lockstep", NAMES, command_timeout=timeout, effort_timeout=0.1)


def ask(book, t_ns, stopping=lambda: False):
    return book.command_for(t_ns, book.generation, lambda: HOLD.copy(), stopping)


def test_invalid_commands_are_rejected_counted_and_not_applied():
    book = lockstep()
    assert "joint names" in book.receive(NAMES[::-1], np.zeros(7), 0)
    assert "7 finite values" in book.receive(NAMES, np.zeros(6), 0)
    assert "7 finite values" in book.receive(NAMES, [0, 0, 0, np.nan, 0, 0, 0], 0)
    assert book.receive(NAMES, [1, 2, 3, 4, 5, 6, 7], 4 * MS) is None
    assert book.rejected == 3 and book.pending() == [4 * MS]
    with pytest.raises(ValueError, match="mode"):
        EffortCommands("realtime", NAMES, 1.0, 1.0)


def test_lockstep_answers_by_stamp_and_drops_the_stale_ones():
    book = lockstep()
    for k in (0, 4, 8, 12):
        book.receive(NAMES, np.full(7, float(k)), k * MS)
    tau, transition = ask(book, 8 * MS)
    assert tau.tolist() == [8.0] * 7  # the one answering this state, not the latest nor the oldest
    assert book.pending() == [12 * MS]  # older ones go, a later one stays for its state
    assert book.missed == 0 and not book.watchdog.holding


def test_lockstep_waits_for_a_late_command_from_another_thread():
    book = lockstep(timeout=5.0)
    timer = threading.Timer(0.05, book.receive, (NAMES, np.full(7, 3.0), 20 * MS))
    began = time.monotonic()
    timer.start()
    tau, _ = ask(book, 20 * MS)
    timer.join()
    assert tau.tolist() == [3.0] * 7
    assert 0.04 < time.monotonic() - began < 4.0  # woken by the command, not by the timeout
    assert book.missed == 0


def test_a_command_that_does_not_come_is_a_miss_answered_with_the_hold_reported_once():
    book = lockstep(timeout=0.05)
    book.reset(0)
    began = time.monotonic()
    tau, first = ask(book, 1000 * MS)  # 1 s into the episode: past the quiet wait for a first command
    assert time.monotonic() - began >= 0.05  # it waited the whole command_timeout
    assert tau.tolist() == HOLD.tolist() and book.missed == 1
    assert first.holding and "within command_timeout 0.05 s" in first.message
    _, second = ask(book, 1004 * MS)
    assert second is None and book.missed == 2 and book.watchdog.holds == 1  # a hold starts once
    book.receive(NAMES, np.ones(7), 1008 * MS)
    tau, resumed = ask(book, 1008 * MS)
    assert tau.tolist() == [1.0] * 7 and not resumed.holding and "(2 steps)" in resumed.message
    warn, message, values = book.status()
    assert not warn and message == "applying effort commands"
    assert values == {"mode": "lockstep", "holding": "false", "holds": "1", "held_steps": "2",
                      "command_timeout": "0.05", "missed_commands": "2", "rejected_commands": "0"}


def test_an_episodes_first_state_waits_quietly_within_the_timeout():
    book = lockstep(timeout=0.05)
    book.reset(2000 * MS)
    _, transition = ask(book, 2000 * MS)
    assert transition is None and book.missed == 1 and book.watchdog.holding
    assert book.status()[0] is False  # holding, but not for a reported reason


def test_a_reset_ends_a_pending_wait_and_forgets_the_old_episodes_answers():
    book = lockstep(timeout=5.0)
    book.receive(NAMES, np.ones(7), 100 * MS)
    generation = book.generation
    threading.Timer(0.05, book.reset, (200 * MS,)).start()
    began = time.monotonic()
    tau, transition = book.command_for(40 * MS, generation, lambda: HOLD, lambda: False)
    assert tau is None and transition is None and time.monotonic() - began < 4.0
    assert book.generation == generation + 1 and book.pending() == [] and book.missed == 0


def test_shutting_down_ends_a_wait_with_the_hold_and_counts_no_miss():
    book = lockstep(timeout=5.0)
    tau, transition = ask(book, 0, stopping=lambda: True)
    assert tau.tolist() == HOLD.tolist() and transition is None and book.missed == 0


class Wall:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def test_free_running_applies_the_latest_fresh_command_and_holds_when_it_goes_stale():
    wall = Wall()
    book = EffortCommands("free_running", NAMES, command_timeout=2.0, effort_timeout=0.1, wall=wall)
    book.reset(0)
    tau, _ = ask(book, 0)
    assert tau.tolist() == HOLD.tolist()  # no command yet
    book.receive(NAMES, np.ones(7), 0)
    book.receive(NAMES, np.full(7, 2.0), 4 * MS)
    assert ask(book, 8 * MS)[0].tolist() == [2.0] * 7  # the latest, stamped within effort_timeout
    wall.now += 0.2  # no command for 0.2 wall s: the controller died
    tau, transition = ask(book, 12 * MS)
    assert tau.tolist() == HOLD.tolist() and transition.holding and "wall time" in transition.message
    warn, message, values = book.status()
    assert warn and message.startswith("holding: no effort command for 0.200 s")
    assert values["effort_timeout"] == "0.1" and "command_timeout" not in values
    book.receive(NAMES, np.full(7, 3.0), 12 * MS)
    tau, transition = ask(book, 16 * MS)
    assert tau.tolist() == [3.0] * 7 and not transition.holding and book.missed == 0


# ------------------------------------------------------------------------------ the caller's own input (take)
class Inbox:
    """A stand-in for regolith_ros.polled.PolledSubscription: take(timeout) hands what has come
    (messages queued by `arrive`) to the book, else sleeps the timeout out on a fake wall clock."""

    def __init__(self, book, wall):
        self.book, self.wall, self.queue, self.timeouts = book, wall, [], []

    def arrive(self, value, stamp_ns, after_takes=0):
        self.queue.append((after_takes, value, stamp_ns))

    def __call__(self, timeout):
        self.timeouts.append(timeout)
        ready = [m for m in self.queue if m[0] < len(self.timeouts)]
        for m in ready:
            self.queue.remove(m)
            self.book.receive(NAMES, np.full(7, m[1]), m[2])
        if not ready:
            self.wall.now += timeout
        return len(ready)


def test_lockstep_takes_its_own_input_until_the_answer_comes_holding_no_lock_meanwhile():
    wall = Wall()
    book = EffortCommands("lockstep", NAMES, command_timeout=1.0, effort_timeout=0.1, wall=wall)
    inbox = Inbox(book, wall)
    inbox.arrive(1.0, 4 * MS, after_takes=2)  # the answer to an older state, then this state's
    inbox.arrive(2.0, 8 * MS, after_takes=3)
    locked = []
    take = inbox.__call__

    def checked(timeout):  # another thread (a reset, the executor) may take the book's lock meanwhile
        # (from another thread: the book's lock is reentrant, this thread would always get it)
        got = []

        def other():
            got.append(book._lock.acquire(blocking=False))
            if got[-1]:
                book._lock.release()
        thread = threading.Thread(target=other)
        thread.start()
        thread.join()
        locked.append(got[-1])
        return take(timeout)

    tau, transition = book.command_for(8 * MS, book.generation, lambda: HOLD, lambda: False, checked)
    assert tau.tolist() == [2.0] * 7 and book.missed == 0 and transition is None
    assert inbox.timeouts == [0.1, 0.1, 0.1, 0.1] and all(locked)  # in slices of at most 0.1 s
    assert book.pending() == []  # the older answer went with it


def test_lockstep_take_times_out_into_a_miss_and_a_reset_during_a_take_ends_the_wait():
    wall = Wall()
    book = EffortCommands("lockstep", NAMES, command_timeout=0.25, effort_timeout=0.1, wall=wall)
    book.reset(0)
    inbox = Inbox(book, wall)
    tau, transition = book.command_for(1000 * MS, book.generation, lambda: HOLD, lambda: False, inbox)
    assert tau.tolist() == HOLD.tolist() and book.missed == 1 and transition.holding
    assert np.allclose(inbox.timeouts, [0.1, 0.1, 0.05])  # the last slice: what was left of the timeout
    generation = book.generation

    def reset_meanwhile(timeout):
        book.reset(2000 * MS)
        return 0

    assert book.command_for(1004 * MS, generation, lambda: HOLD, lambda: False, reset_meanwhile) == (None, None)


def test_free_running_takes_what_came_without_waiting():
    wall = Wall()
    book = EffortCommands("free_running", NAMES, command_timeout=2.0, effort_timeout=0.1, wall=wall)
    book.reset(0)
    inbox = Inbox(book, wall)
    inbox.arrive(5.0, 0)
    inbox.wall = Wall()  # what it would sleep must not move the book's clock: it does not wait at all
    tau, _ = book.command_for(4 * MS, book.generation, lambda: HOLD, lambda: False, inbox)
    assert tau.tolist() == [5.0] * 7 and inbox.timeouts == [0.0]
