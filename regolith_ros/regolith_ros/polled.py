"""A subscription that a node's own thread takes from, instead of its executor.

rclpy's single-threaded executor spends about 1.3 ms of Python (with the GIL) on every message it
hands out on the 2-core VM: the wait set rebuilt, the entity looked up, the callback dispatched.
The lockstep simulator's stepping thread needs the GIL for the particles' half while the effort
command arrives, so the executor's work on it lengthened every physics step (bench_graph.py,
docs/benchmarks.md). A PolledSubscription is created in a callback group that no executor runs
(PolledGroup); the thread that needs the messages waits on its own wait set (GIL released while
waiting) and takes them itself: one take, one callback, no dispatch.

    sub = PolledSubscription(node, JointEffortCommand, "joint_effort_command", qos, on_message)
    sub.take(timeout=0.1)  # wait up to 0.1 s for messages, hand each to on_message; the count
    sub.wake()             # from any thread: a pending take returns at once (a reset, a stop)

Only one thread may take. rclpy has no public take API: this uses the handles its own executor and
rclpy.wait_for_message use (tests/test_regolith_ros.py holds it to them). What no executor runs
includes the subscription's QoS event handlers: an incompatible publisher is not logged (it shows as
no publisher matched: the simulator's start-up wait names the controller missing).
"""

from __future__ import annotations

from collections.abc import Callable

from rclpy.callback_groups import CallbackGroup
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy


class PolledGroup(CallbackGroup):
    """A callback group no executor runs: its entities are taken by their owner's thread."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


class PolledSubscription:
    """See the module docstring. on_message(msg) runs on the taking thread."""

    def __init__(self, node, msg_type, topic: str, qos, on_message: Callable):
        self._on_message = on_message
        self.subscription = node.create_subscription(msg_type, topic, on_message, qos,
                                                     callback_group=PolledGroup())
        # the wake-up guard: also in a PolledGroup, so that the node's executor never waits on it
        self._guard = node.create_guard_condition(lambda: None, callback_group=PolledGroup())
        self._wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, node.context.handle)
        self._node, self._destroyed = node, False

    @property
    def topic_name(self) -> str:
        return self.subscription.topic_name

    def get_publisher_count(self) -> int:
        return self.subscription.get_publisher_count()

    def take(self, timeout: float = 0.0) -> int:
        """Hand every message waiting to on_message; with none, wait up to `timeout` s (or until
        wake()) for some first. Returns how many were handed over; 0 once the context is shut down
        or the subscription destroyed (from outside, e.g. a signal: nothing more will come)."""
        try:
            taken = self._drain()
            if taken or timeout <= 0:
                return taken
            ws = self._wait_set
            ws.clear_entities()
            with self.subscription.handle, self._guard.handle:
                ws.add_subscription(self.subscription.handle)
                ws.add_guard_condition(self._guard.handle)
                ws.wait(int(timeout * 1e9))  # releases the GIL
            return self._drain()
        except Exception:  # noqa: BLE001 (rclpy's errors on a dead context or handle: no common base)
            if self._node.context.ok() and not self._destroyed:
                raise
            return 0

    def destroy(self) -> None:
        """Release the wait set, the guard and the subscription (after the taking thread stopped)."""
        self._destroyed = True
        self._wait_set.destroy_when_not_in_use()
        self._node.destroy_guard_condition(self._guard)
        self._node.destroy_subscription(self.subscription)

    def wake(self) -> None:
        """End a pending take() now (any thread)."""
        self._guard.trigger()

    def _drain(self) -> int:
        sub, taken = self.subscription, 0
        with sub.handle:
            while True:
                got = sub.handle.take_message(sub.msg_type, sub.raw)
                if got is None:
                    return taken
                self._on_message(got[0])
                taken += 1
