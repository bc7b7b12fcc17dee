"""run_node(): every node's main(), one pattern.

rclpy.init (a bad --params-file or ROS argument: one line, exit 2), the node built (a bad parameter:
one line, exit 2), spun until Ctrl-C / SIGTERM or the context ends, then a clean shutdown in which
the node still gets to act (the controller's zero torque, the policy's report): exit 0, or what the
node's own loop returns. Own signal handling by default: rclpy's handler shuts the context down at
once, while the executor may be taking a message (seen: "Unable to convert call argument" raised out
of spin) and before a node's last messages went out.
"""

from __future__ import annotations

import faulthandler
import signal
import sys
import threading
from typing import Callable

from regolith_ros.parameters import init

INVALID = 2  # exit code of a node refused at start-up (its arguments or parameters)


def run_node(make_node: Callable, args=None, *, name: str, errors: tuple = (ValueError,),
             failure: str = "invalid parameters", on_ready: Callable | None = None,
             spin: Callable | None = None, on_stop: Callable | None = None, own_signals: bool = True,
             shutdown_timeout: float = 1.0, stream=None) -> int:
    """Run one node to its end and return the process's exit code.

    make_node(): builds the node (a Node subclass); `errors` it raises are reported as
    "[name] <failure>: <error>" on `stream` (stderr) with exit code 2.
    on_ready(node): after it is built (a log line). spin(node, executor, stop): the node's own loop,
    returning an exit code, instead of spinning the executor until `stop` (a threading.Event set by
    SIGINT / SIGTERM) is set. on_stop(node, executor): at the end, before the executor and the node
    are destroyed (check rclpy.ok() before publishing: a context shut down from outside is gone).
    own_signals=False keeps rclpy's handlers (a KeyboardInterrupt ends the spin)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions

    stream = stream or sys.stderr
    # a crash in native code (rclpy, DDS, torch) prints every thread's Python stack to stderr, which
    # the launcher forwards: the one trace a segfault leaves (a policy died by SIGSEGV once in CI)
    faulthandler.enable()
    try:
        init(args, **({"signal_handler_options": SignalHandlerOptions.NO} if own_signals else {}))
    except ValueError as err:  # a missing --params-file, bad ROS arguments
        print(f"[{name}] {failure}: {err}", file=stream, flush=True)
        return INVALID
    stop = threading.Event()
    if own_signals:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: stop.set())
    try:
        node = make_node()
    except errors as err:
        print(f"[{name}] {failure}: {err}", file=stream, flush=True)
        rclpy.try_shutdown()
        return INVALID
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    rc = 0
    try:
        if on_ready is not None:
            on_ready(node)
        if spin is not None:
            rc = spin(node, executor, stop) or 0
        else:
            while rclpy.ok() and not stop.is_set():
                executor.spin_once(timeout_sec=0.05)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        stop.set()
        if on_stop is not None:
            on_stop(node, executor)
        executor.shutdown(timeout_sec=shutdown_timeout)
        node.destroy_node()
        rclpy.try_shutdown()
    return rc
