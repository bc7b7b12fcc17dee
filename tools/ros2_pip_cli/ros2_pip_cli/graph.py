"""A temporary hidden node for one CLI call, plus ROS graph queries (topics, nodes, types).

There is no ros2 daemon here, so every call discovers the graph itself. CliNode waits at least
`--spin-time` seconds (0.5 by default, like ros2cli's DirectNode), then until the graph has been
unchanged for SETTLE_QUIET seconds. Fast DDS sometimes only answers a new participant with its
next periodic announcement (every 3 s), so while no other node is visible at all the wait goes on
up to EMPTY_GRAPH_WAIT seconds in total; a busy graph is capped at `--spin-time` +
SETTLE_MAX_EXTRA seconds.
"""

from __future__ import annotations

import os
import time
from typing import Callable, List, Optional, Tuple

NODE_NAME_PREFIX = '_ros2cli'
DEFAULT_SPIN_TIME = 0.5
SETTLE_QUIET = 0.3        # graph unchanged this long => discovery considered settled
SETTLE_MAX_EXTRA = 1.5    # at most this much longer than --spin-time (graph still changing)
EMPTY_GRAPH_WAIT = 3.5    # total wait while no other node has been discovered


def default_node_name() -> str:
    return f'{NODE_NAME_PREFIX}_{os.getpid()}'


def add_node_arguments(parser, *, daemon: bool = True) -> None:
    """The node options of the real ros2cli (the daemon ones are accepted and ignored)."""
    parser.add_argument(
        '--spin-time', type=float, default=DEFAULT_SPIN_TIME,
        help='Spin time in seconds to wait for discovery (default: %(default)s)')
    parser.add_argument(
        '-s', '--use-sim-time', action='store_true', default=False,
        help='Enable ROS simulation time')
    if daemon:
        parser.add_argument(
            '--no-daemon', action='store_true', default=False,
            help='Do not spawn nor use an already running daemon (this ros2 has no daemon)')


class CliNode:
    """Context manager: rclpy.init, one hidden node, discovery wait; shutdown on exit."""

    def __init__(self, args=None, *, node_name: Optional[str] = None, discover: bool = True):
        import rclpy
        from rclpy.parameter import Parameter

        self._rclpy = rclpy
        rclpy.init(args=[])
        use_sim_time = bool(getattr(args, 'use_sim_time', False))
        overrides = [Parameter('use_sim_time', value=True)] if use_sim_time else []
        self.node = rclpy.create_node(
            node_name or default_node_name(), start_parameter_services=False,
            enable_rosout=False, parameter_overrides=overrides,
            automatically_declare_parameters_from_overrides=bool(overrides))
        if discover:
            spin_time = getattr(args, 'spin_time', DEFAULT_SPIN_TIME)
            self.settle(spin_time if spin_time is not None else DEFAULT_SPIN_TIME)

    def _snapshot(self):
        return (sorted(self.node.get_node_names_and_namespaces()),
                sorted((n, tuple(t)) for n, t in self.node.get_topic_names_and_types()))

    def _sees_other_nodes(self, snapshot) -> bool:
        own = (self.node.get_name(), self.node.get_namespace())
        return any(tuple(n) != own for n in snapshot[0])

    def settle(self, spin_time: float) -> None:
        """Wait for discovery (see the module docstring)."""
        start = time.monotonic()
        deadline_min = start + max(spin_time, 0.0)
        deadline_max = deadline_min + SETTLE_MAX_EXTRA
        deadline_empty = start + max(spin_time, EMPTY_GRAPH_WAIT)
        last = self._snapshot()
        last_change = start
        while True:
            now = time.monotonic()
            others = self._sees_other_nodes(last)
            if now >= (deadline_max if others else deadline_empty):
                return
            if others and now >= deadline_min and now - last_change >= SETTLE_QUIET:
                return
            time.sleep(0.05)
            snap = self._snapshot()
            if snap != last:
                last, last_change = snap, time.monotonic()

    def __enter__(self):
        return self.node

    def __exit__(self, exc_type, exc_value, tb):
        try:
            self.node.destroy_node()
        except Exception:
            pass
        self._rclpy.try_shutdown()
        return False


def wait_for(predicate: Callable[[], bool], timeout: float, period: float = 0.1) -> bool:
    """Poll predicate until true or timeout (seconds); returns its last value."""
    deadline = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= deadline:
            return False
        time.sleep(period)


def is_hidden_name(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/'))


def get_topic_names_and_types(node, include_hidden_topics: bool = False) -> List[Tuple[str, List[str]]]:
    from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
    result = node.get_topic_names_and_types()
    if not include_hidden_topics:
        result = [(n, t) for (n, t) in result if not topic_or_service_is_hidden(n)]
    return result


def expand_topic(node, topic: str) -> str:
    """Fully qualified topic name; RuntimeError for an invalid one."""
    import rclpy
    from rclpy.expand_topic_name import expand_topic_name
    from rclpy.validate_full_topic_name import validate_full_topic_name
    try:
        expanded = expand_topic_name(topic, node.get_name(), node.get_namespace())
    except ValueError as e:
        raise RuntimeError(e) from e
    try:
        validate_full_topic_name(expanded)
    except rclpy.exceptions.InvalidTopicNameException as e:
        raise RuntimeError(e) from e
    return expanded


def get_topic_types(node, topic: str) -> Optional[List[str]]:
    expanded = expand_topic(node, topic)
    for name, types in get_topic_names_and_types(node, include_hidden_topics=True):
        if name == expanded:
            return list(types)
    return None


def _get_msg_class(node, topic: str):
    from .interfaces import get_message
    types = get_topic_types(node, topic)
    if types is None:
        return None
    if len(types) > 1:
        raise RuntimeError(f"Cannot echo topic '{topic}', as it contains more than one type: "
                           f"[{', '.join(types)}]")
    try:
        return get_message(types[0])
    except (AttributeError, ModuleNotFoundError, ValueError):
        raise RuntimeError(f"The message type '{types[0]}' is invalid") from None


def get_msg_class(node, topic: str, blocking: bool = False):
    """Message class of a topic from the graph; with blocking, wait until the topic appears
    (printing the warning of ros2topic once)."""
    import rclpy
    msg_class = _get_msg_class(node, topic)
    if msg_class is not None:
        return msg_class
    print(f'WARNING: topic [{topic}] does not appear to be published yet')
    while blocking and rclpy.ok():
        time.sleep(0.1)
        msg_class = _get_msg_class(node, topic)
        if msg_class is not None:
            return msg_class
    return None


def get_node_names(node, include_hidden_nodes: bool = False) -> List[Tuple[str, str, str]]:
    """(name, namespace, full_name) of the nodes in the graph, without this CLI's own node."""
    own = (node.get_name(), node.get_namespace())
    result = []
    for name, namespace in node.get_node_names_and_namespaces():
        if (name, namespace) == own:
            continue
        if not include_hidden_nodes and (not name or name.startswith('_')):
            continue
        full = namespace + ('' if namespace.endswith('/') else '/') + name
        result.append((name, namespace, full))
    return result
