"""The simulator's effort-command watchdog (regolith_sim.effort_watchdog) on its own: a command is applied
while fresh by its stamp and by the wall clock, the robot holds otherwise, each hold is reported once
when it starts and once when commands resume, and an episode's start waits for its own command."""

from __future__ import annotations

import numpy as np
import pytest

from regolith_sim.effort_watchdog import EffortWatchdog

DT = 0.004
HOLD = np.full(7, -1.0)
TAU = np.arange(7.0)


def test_fresh_commands_are_applied_and_a_silent_controller_is_held_once():
    dog = EffortWatchdog(0.1)
    assert dog.holding
    tau, event = dog.select(0.0, 100.0, HOLD)  # before the first command: a quiet hold
    assert tau is HOLD and event is None and not dog.reported
    dog.receive(TAU, 0.0, 100.001)
    tau, event = dog.select(DT, 100.004, HOLD)
    np.testing.assert_array_equal(tau, TAU)
    assert event is None and not dog.holding  # (the episode's first command hands over quietly)
    # The controller answers every state, then dies at t = 0.4 s: the last command is applied until it
    # is timeout old by its stamp, then the robot holds, reported once.
    events = []
    for k in range(2, 200):
        t, wall = k * DT, 100.0 + k * DT
        if t <= 0.4:
            dog.receive(TAU + k, t - DT, wall)
        tau, event = dog.select(t, wall, HOLD)
        if event is not None:
            events.append((k, event))
        if t < 0.49:
            assert tau is not HOLD, k
        elif t > 0.51:
            assert tau is HOLD, k
    assert len(events) == 1
    k, event = events[0]
    assert event.holding and 0.49 <= k * DT <= 0.51 and event.time == k * DT
    assert "0.396 s" in event.message and "effort_timeout 0.1" in event.message
    assert dog.holding and dog.reported and dog.holds == 1 and dog.held_steps == 1 + 200 - k  # (and the first wait)
    # commands resume (a restarted controller answers the current state): handed back, reported once
    dog.receive(TAU, 200 * DT, 100.8)
    tau, event = dog.select(201 * DT, 100.804, HOLD)
    np.testing.assert_array_equal(tau, TAU)
    assert not event.holding and f"({200 - k} steps)" in event.message and "applying them again" in event.message
    assert dog.select(202 * DT, 100.808, HOLD)[1] is None and dog.holds == 1


def test_the_wall_clock_catches_what_the_stamp_does_not():
    """A robot clock that runs slow (real_time_factor 0.01) keeps a dead controller's last stamp young
    for 10 s of wall time: the wall age holds it after the timeout."""
    dog = EffortWatchdog(0.1)
    dog.receive(TAU, 1.0, 50.0)
    assert dog.select(1.0004, 50.04, HOLD)[0] is not HOLD
    tau, event = dog.select(1.0012, 50.12, HOLD)
    assert tau is HOLD and event.holding and "0.120 s of wall time" in event.message


def test_commands_of_another_clock_or_episode_are_not_applied():
    dog = EffortWatchdog(0.1)
    dog.receive(TAU, 0.5, 10.0)
    tau, event = dog.select(0.3, 10.0, HOLD)  # stamped ahead of the robot's time: not its clock
    assert tau is HOLD and "ahead of the robot's time" in event.message
    assert not dog.receive(TAU, 0.2, 10.0)  # older than the command held: a late duplicate
    # a new episode starting at 2.0 s: the old one's command is forgotten, a late answer to it ignored
    dog.reset(2.0)
    assert not dog.receive(TAU, 1.996, 10.1)
    assert dog.select(2.004, 10.104, HOLD) == (HOLD, None)  # waits quietly for the episode's first command
    tau, event = dog.select(2.2, 10.3, HOLD)  # ... for longer than the timeout: reported
    assert tau is HOLD and event.holding and "no effort command for this episode yet" in event.message
    assert dog.receive(TAU, 2.2, 10.3)
    tau, event = dog.select(2.204, 10.304, HOLD)
    np.testing.assert_array_equal(tau, TAU)
    assert not event.holding


def test_lockstep_misses_are_reported_the_same_way():
    dog = EffortWatchdog(2.0)
    assert dog.applied(0.0) is None
    event = dog.missed(0.004, "no effort command for t=0.004 s within 2.0 s")
    assert event.holding and "within 2.0 s" in event.message and dog.reason.startswith("no effort command")
    assert dog.missed(0.008, "again") is None and dog.held_steps == 2
    event = dog.applied(0.012)
    assert not event.holding and "(2 steps)" in event.message and dog.reason == ""


def test_timeout_must_be_positive():
    with pytest.raises(ValueError, match="> 0"):
        EffortWatchdog(0.0)
