"""Outbox: a node's publishing on a thread of its own, in the order given.

rclpy's publish converts the message to C and writes it to every matched reader before it returns,
holding the GIL throughout: in the lockstep simulator about 2 ms of every 4 ms physics step went to
the state's three messages and the wrench, on the step's critical path. Handed to this thread, they
go out while the stepping thread runs the particles' half (Warp's kernels release the GIL), on the
other core. One FIFO thread for all of a node's topics keeps the order of publication, across
topics too, exactly what it was; flush() waits until everything handed over is published (before
waiting for readers' acknowledgements, at shutdown).

threaded=False publishes on the caller's thread instead: a free-running simulator never waits for
its controller, so the stepping thread would keep the GIL from this thread and its queue, the
states included, would fall behind the robot (a hold for stale commands under load).
"""

from __future__ import annotations

import queue
import threading


class Outbox:
    def __init__(self, on_error=None, threaded: bool = True):
        self._queue: queue.Queue = queue.Queue()
        self._on_error = on_error  # (exception) -> None; None: ignored (a context shutting down)
        self._thread = threading.Thread(target=self._run, name="outbox", daemon=True) if threaded else None
        if self._thread is not None:
            self._thread.start()

    def send(self, publisher, msg) -> None:
        """publisher.publish(msg) soon, after everything sent before; msg must not change after."""
        if self._thread is None:
            self._publish(publisher, msg)
        else:
            self._queue.put((publisher, msg))

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything sent so far is published; False if the timeout passed first."""
        if self._thread is None:
            return True
        done = threading.Event()
        self._queue.put((None, done))
        return done.wait(timeout)

    def close(self, timeout: float = 2.0) -> None:
        """Publish what is queued, then end the thread."""
        if self._thread is not None:
            self._queue.put(None)
            self._thread.join(timeout)

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            publisher, msg = item
            if publisher is None:  # a flush marker
                msg.set()
                continue
            self._publish(publisher, msg)

    def _publish(self, publisher, msg) -> None:
        try:
            publisher.publish(msg)
        except Exception as err:  # noqa: BLE001 (a destroyed publisher or context: shutting down)
            if self._on_error is not None:
                self._on_error(err)
