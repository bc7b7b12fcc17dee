"""The controller's lockstep gate (regolith_osc_controller.lockstep) without DDS: which states wait,
which commands apply, and what the resend timer decides."""

from __future__ import annotations

import numpy as np
import pytest

from regolith_osc_controller.lockstep import LockstepGate, Verdict

PERIOD = 20_000_000  # 50 Hz
Q = np.zeros(7)


def gate(**kwargs) -> LockstepGate:
    options = dict(enabled=True, period_ns=PERIOD, wait_timeout=2.0, resend_period=1.0, max_queued=3)
    return LockstepGate(**{**options, **kwargs})


def test_without_lockstep_nothing_waits_and_every_command_applies():
    g = gate(enabled=False)
    g.episode_started(10 * PERIOD)
    assert not g.waits_for_command(0) and not g.waits_for_command(PERIOD)
    for t in (0, PERIOD, PERIOD, 5 * PERIOD):  # repeated, early or before the episode: all applied
        assert g.classify(t, "cmd", last_state_ns=0) is Verdict.APPLY
        assert g.applied(t) is False
    assert (g.duplicates, g.stale) == (0, 0)


def test_a_tick_state_is_held_until_its_command_is_applied_once():
    g = gate()
    assert g.waits_for_command(PERIOD) and not g.waits_for_command(PERIOD + 4_000_000)  # ticks only
    assert g.hold("state", PERIOD, Q, Q, now=0.0) is None
    assert g.is_pending(PERIOD) and not g.is_pending(2 * PERIOD)
    assert g.classify(PERIOD, "cmd", last_state_ns=0) is Verdict.APPLY
    assert g.applied(PERIOD) is True  # the held state is answered now
    assert g.release().state == "state" and g.pending is None and g.release() is None
    assert not g.waits_for_command(PERIOD)  # the same stamp again (a replay's duplicate) is not held
    assert g.classify(PERIOD, "cmd", last_state_ns=PERIOD) is Verdict.DUPLICATE and g.duplicates == 1


def test_states_queue_behind_a_held_one_in_order_up_to_max_queued():
    g = gate()
    g.hold("held", 0, Q, Q, now=0.0)
    assert [g.queue(s) for s in ("a", "b", "c", "d")] == [False, False, False, True]  # 4 > 3: answer now
    assert g.next_queued() is None  # not while one is held
    g.release()
    assert [g.next_queued() for _ in range(5)] == ["a", "b", "c", "d", None]


def test_a_command_before_its_state_is_kept_for_it_the_newest_eight():
    g = gate()
    last = 0
    for k in range(1, 11):
        assert g.classify(k * PERIOD, f"cmd{k}", last_state_ns=last) is Verdict.EARLY
    assert g.hold("s1", PERIOD, Q, Q, now=0.0) is None and g.hold("s2", 2 * PERIOD, Q, Q, now=0.0) is None
    assert g.hold("s3", 3 * PERIOD, Q, Q, now=0.0) == "cmd3"  # the oldest two were dropped
    # the held state's own command is not early even if newer than the last answered state
    assert g.classify(3 * PERIOD, "again", last_state_ns=0) is Verdict.APPLY


def test_commands_before_the_episode_are_stale():
    g = gate()
    g.episode_started(100 * PERIOD)
    assert g.is_stale(99 * PERIOD) and not g.is_stale(100 * PERIOD)
    assert g.classify(99 * PERIOD, "old", last_state_ns=100 * PERIOD) is Verdict.STALE and g.stale == 1
    assert g.classify(100 * PERIOD, "new", last_state_ns=100 * PERIOD) is Verdict.APPLY


def test_an_episode_start_drops_older_early_commands_and_another_runs_applied_stamps():
    g = gate()
    g.applied(40 * PERIOD)
    g.applied(60 * PERIOD)  # a restarted simulator announces stamps it used before
    g.classify(45 * PERIOD, "old", last_state_ns=40 * PERIOD)
    g.classify(55 * PERIOD, "new", last_state_ns=40 * PERIOD)
    g.episode_started(50 * PERIOD)
    assert g.hold("s", 45 * PERIOD, Q, Q, now=0.0) is None  # the previous episode's: gone
    g.release()
    assert g.waits_for_command(60 * PERIOD) and not g.waits_for_command(40 * PERIOD)
    assert g.hold("s", 55 * PERIOD, Q, Q, now=0.0) == "new"


def test_time_going_back_forgets_the_stamps_of_the_other_run():
    g = gate()
    g.episode_started(50 * PERIOD)
    g.applied(60 * PERIOD)
    g.classify(70 * PERIOD, "early", last_state_ns=60 * PERIOD)
    g.time_went_back(10 * PERIOD)
    assert g.episode_stamp_ns is None and g.waits_for_command(60 * PERIOD)
    assert g.hold("s", 70 * PERIOD, Q, Q, now=0.0) is None  # the early command went with the other run


def test_the_timer_resends_every_period_and_misses_after_the_wait():
    g = gate(wait_timeout=2.5, resend_period=1.0)
    assert g.tick(100.0) == (False, False)  # nothing held
    g.hold("s", 0, Q, Q, now=0.0)
    assert g.tick(0.5) == (False, False)
    assert g.tick(1.1) == (True, False) and g.tick(1.5) == (False, False)
    assert g.tick(2.2) == (True, False) and g.resent == 2
    assert g.tick(2.6) == (False, True) and g.missed == 1


@pytest.mark.parametrize("wait, resend, period", [(2.0, 1.0, 0.1), (10.0, 1.0, 0.1), (0.2, 1.0, 0.02),
                                                  (0.01, 0.01, 0.005)])
def test_timer_period_is_a_tenth_of_the_shorter_period_within_5_to_100_ms(wait, resend, period):
    assert gate(wait_timeout=wait, resend_period=resend).timer_period == pytest.approx(period)
