"""The simulator's publishing thread (regolith_sim.nodes.outbox) with stand-in publishers, no DDS."""

from __future__ import annotations

import threading
import time

from regolith_sim.nodes.outbox import Outbox


class Recorder:
    """A publisher that records (its name, the message) in one shared list, optionally slowly."""

    def __init__(self, name, log, delay=0.0, fail=False):
        self.name, self.log, self.delay, self.fail = name, log, delay, fail

    def publish(self, msg):
        time.sleep(self.delay)
        if self.fail:
            raise RuntimeError(f"{self.name} is gone")
        self.log.append((self.name, msg, threading.current_thread().name))


def test_messages_go_out_in_the_order_given_across_topics_on_its_own_thread():
    log = []
    clock, state = Recorder("clock", log, delay=0.001), Recorder("state", log)
    box = Outbox()
    for k in range(20):
        box.send(clock, k)
        box.send(state, k)
    assert box.flush(timeout=5.0)
    assert [(n, m) for n, m, _ in log] == [(n, k) for k in range(20) for n in ("clock", "state")]
    assert {thread for _, _, thread in log} == {"outbox"}
    box.close()


def test_flush_waits_for_what_was_sent_and_close_publishes_the_rest():
    log = []
    slow = Recorder("slow", log, delay=0.05)
    box = Outbox()
    box.send(slow, 1)
    assert not box.flush(timeout=0.001) and log == []  # still publishing
    assert box.flush(timeout=5.0) and len(log) == 1
    box.send(slow, 2)
    box.send(slow, 3)
    box.close()
    assert [m for _, m, _ in log] == [1, 2, 3]


def test_a_failing_publish_is_reported_and_the_rest_still_goes_out():
    log, errors = [], []
    box = Outbox(on_error=errors.append)
    box.send(Recorder("gone", log, fail=True), 1)
    box.send(Recorder("ok", log), 2)
    assert box.flush(timeout=5.0)
    assert [str(e) for e in errors] == ["gone is gone"] and [m for _, m, _ in log] == [2]
    box.close()


def test_unthreaded_it_publishes_at_once_on_the_callers_thread():
    log = []
    box = Outbox(threaded=False)
    box.send(Recorder("state", log), 1)
    assert [(n, m) for n, m, _ in log] == [("state", 1)] and log[0][2] == threading.current_thread().name
    assert box.flush(timeout=0.0)
    box.close()
