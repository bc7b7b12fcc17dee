"""Recorder node: records topics to a rosbag2 MCAP bag (what `ros2 bag record` does).

Usage (same options as `ros2 bag record`, see add_record_arguments)::

    ros2 run regolith_bringup recorder -a -o runs/episode_0001 [--ros-args ...]

Each option has a ROS parameter of the same name (RecorderConfig, config/recorder.yaml: the graph
launcher's way); an option given on the command line wins over its parameter.

Subscribes with raw=True (the serialized bytes go to the bag untouched) to every matching topic,
polls the graph for new topics (every --polling-interval ms), and asks each topic for a QoS that
is compatible with all of its publishers: RELIABLE / TRANSIENT_LOCAL only when every publisher
offers it, as rosbag2 does, so latched messages published before the recorder started are
recorded too. The offered QoS of the publishers and their type hash go into the bag.

No message loss at full rate: each subscription keeps a deep queue (RECORD_QUEUE_DEPTH) in DDS,
and a callback drains everything queued on every subscription before returning (the executor
itself hands over only one message per subscription per wait), so a burst never overflows the
queue while the Python side catches up. After a callback that recorded something the loop waits
RECORD_BATCH_S before the next wait, so that one wait takes a batch: rclpy's executor spends about
half a millisecond of Python building each wait set, which one wait per message (1500 per second
in the default graph) made most of the recorder's CPU. log_time is the receive time (the
middleware's reception timestamp; sim time with --use-sim-time), publish_time the publisher's
source timestamp, sequence the publication sequence number.

SIGINT / SIGTERM stop the recording cleanly: queued messages are drained, the MCAP file gets
its summary and metadata.yaml is written; per-topic counts are printed at the end.
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import sys
import threading
import time
from typing import Dict, List, Optional

from rclpy.expand_topic_name import expand_topic_name
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args

from regolith_bringup.bag import BagError, BagWriter
from regolith_bringup.bag import qos as bag_qos
from regolith_bringup.bag.writer import STORAGE_PRESETS
from regolith_bringup.nodes.parameters import (
    DEFAULT_POLLING_MS,
    RECORDER,
    RecorderConfig,
    default_bag_name,
    with_parameters,
)
from regolith_ros.parameters import declare_config
from regolith_ros.run import run_node

RECORD_QUEUE_DEPTH = 1000   # per-topic DDS reader queue; far more than any burst the graph makes
RECORD_BATCH_S = 0.01       # pause after a recording callback (see the module doc); 10 ms of the
                            # fastest topic (250 Hz) is 3 messages, well inside RECORD_QUEUE_DEPTH
DEFAULT_NODE_NAME = 'rosbag2_recorder'
DRAIN_QUIET_S = 0.2         # at shutdown: stop once nothing has arrived for this long ...
DRAIN_MAX_S = 2.0           # ... or after this long


def add_record_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of Jazzy's `ros2 bag record` that this recorder implements."""
    parser.add_argument(
        'topics', nargs='*', default=[], metavar='Topic',
        help='List of topics to record.')
    parser.add_argument(
        '-a', '--all', action='store_true',
        help='Record all topics and services (Exclude hidden topic).')
    parser.add_argument(
        '--all-topics', action='store_true',
        help='Record all topics (Exclude hidden topic).')
    parser.add_argument(
        '-e', '--regex', default='',
        help='Record only topics containing provided regular expression. '
             'Note: --all, --all-topics will override --regex.')
    parser.add_argument(
        '--exclude-regex', default='',
        help='Exclude topics containing provided regular expression. '
             'Works on top of --all, --all-topics, or --regex.')
    parser.add_argument(
        '--exclude-topics', nargs='+', default=[], metavar='Topic',
        help='List of topics not being recorded. Works on top of --all, --all-topics, '
             'or --regex.')
    parser.add_argument(
        '--include-hidden-topics', action='store_true',
        help='Discover and record hidden topics as well. These are topics used internally by '
             'ROS 2 implementation.')
    parser.add_argument(
        '--no-discovery', action='store_true',
        help='Disables topic auto discovery during recording: only topics present at startup '
             'will be recorded.')
    parser.add_argument(
        '-p', '--polling-interval', type=int, default=DEFAULT_POLLING_MS,
        help='Time in ms to wait between querying available topics for recording. It has no '
             'effect if --no-discovery is enabled.')
    parser.add_argument(
        '-o', '--output',
        help='Destination of the bagfile to create, defaults to a timestamped folder in the '
             'current directory.')
    parser.add_argument(
        '-s', '--storage', default='mcap', choices=['mcap'],
        help="Storage identifier to be used, defaults to 'mcap'.")
    parser.add_argument(
        '--storage-preset-profile', default='none', choices=sorted(STORAGE_PRESETS),
        help="Select a configuration preset for storage. 'none' (default): chunked, "
             "uncompressed; 'fastwrite': no chunks; 'zstd_fast' / 'zstd_small': zstd chunks.")
    parser.add_argument(
        '--use-sim-time', action='store_true',
        help='Use simulation time for message timestamps by subscribing to the /clock topic. '
             'Until first /clock message is received, no messages will be written to bag.')
    parser.add_argument(
        '--node-name', default=DEFAULT_NODE_NAME,
        help='Specify the recorder node name. Default is %(default)s.')
    parser.add_argument(
        '--custom-data', nargs='*', default=[], metavar='KEY=VALUE',
        help='Store the custom data in metadata.yaml under '
             '"rosbag2_bagfile_information/custom_data". The key=value pair can appear more '
             'than once. The last value will override the former ones.')
    parser.add_argument(
        '--flush-interval', type=float, default=1.0, metavar='SECONDS',
        help='(regolith) Write the chunk in progress out at least this often, bounding what a '
             'killed recorder loses (default: %(default)s).')


def _message_class(type_name: str):
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def _is_hidden(name: str) -> bool:
    return any(part.startswith('_') for part in name.split('/') if part)


class Recorder:
    """Subscriptions + BagWriter for one node. Single-threaded: run it with one executor."""

    def __init__(self, node, writer: BagWriter, *, topics: Optional[List[str]] = None,
                 all_topics: bool = False, regex: str = '', exclude_regex: str = '',
                 exclude_topics: Optional[List[str]] = None, include_hidden: bool = False,
                 discovery: bool = True, polling_interval_s: float = DEFAULT_POLLING_MS / 1000,
                 use_sim_time: bool = False, log=print):
        self.node = node
        self.writer = writer
        self.explicit = [self._expand(t) for t in (topics or [])]
        self.all_topics = all_topics or (not self.explicit and not regex)
        self.regex = re.compile(regex) if regex else None
        self.exclude_regex = re.compile(exclude_regex) if exclude_regex else None
        self.exclude_topics = {self._expand(t) for t in (exclude_topics or [])}
        self.include_hidden = include_hidden
        self.use_sim_time = use_sim_time
        self.log = log
        self.counts: Dict[str, int] = {}
        self._subscriptions = {}
        self._takers = []  # (topic, subscription, message class) for drain_all
        self._skipped = set()
        self.last_message_time = time.monotonic()
        self._clock = node.get_clock()
        self.discover()
        if discovery:
            node.create_timer(polling_interval_s, self.discover)
        # Bounds what a crash can lose even when messages are rare (BagWriter flushes on write).
        node.create_timer(max(0.05, (writer.flush_interval or 1.0) / 2), writer.maybe_flush)

    def _expand(self, topic: str) -> str:
        return expand_topic_name(topic, self.node.get_name(), self.node.get_namespace())

    def _wanted(self, name: str) -> bool:
        if name in self.exclude_topics:
            return False
        if self.exclude_regex is not None and self.exclude_regex.search(name):
            return False
        if name in self.explicit:
            return True
        if not self.include_hidden and _is_hidden(name):
            return False
        if self.all_topics:
            return True
        return self.regex is not None and self.regex.search(name) is not None

    def discover(self) -> None:
        for name, types in self.node.get_topic_names_and_types():
            if name in self._subscriptions or name in self._skipped or not self._wanted(name):
                continue
            if len(types) != 1:
                self._skip(name, f"topic '{name}' has more than one type ({', '.join(types)})")
                continue
            publishers = self.node.get_publishers_info_by_topic(name)
            if not publishers:
                continue  # only subscribers so far: no offered QoS to match; look again later
            self._subscribe(name, types[0], publishers)

    def _skip(self, name: str, reason: str) -> None:
        self._skipped.add(name)
        self.node.get_logger().warning(f'{reason}; not recording it')

    def _request_qos(self, name: str, publishers):
        """rosbag2's Rosbag2QoS::adapt_request_to_offers, with a deep queue."""
        n = len(publishers)
        reliable = sum(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                       for p in publishers)
        transient = sum(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                        for p in publishers)
        if 0 < reliable < n:
            self.node.get_logger().warning(
                f'Some, but not all, publishers on topic "{name}" are offering RELIABLE. '
                'Falling back to BEST_EFFORT as it will connect to all publishers. '
                'Some messages from Reliable publishers could be dropped.')
        if 0 < transient < n:
            self.node.get_logger().warning(
                f'Some, but not all, publishers on topic "{name}" are offering TRANSIENT_LOCAL. '
                'Falling back to VOLATILE as it will connect to all publishers. '
                'Previously-published latched messages will not be retrieved.')
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=RECORD_QUEUE_DEPTH,
            reliability=ReliabilityPolicy.RELIABLE if reliable == n
            else ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if transient == n
            else DurabilityPolicy.VOLATILE)

    def _subscribe(self, name: str, type_name: str, publishers) -> None:
        try:
            msg_class = _message_class(type_name)
        except (ImportError, AttributeError, ValueError) as e:
            self._skip(name, f"cannot import type '{type_name}' of '{name}' ({e})")
            return
        offered = [bag_qos.profile_from_rclpy(p.qos_profile) for p in publishers]
        hashes = {str(p.topic_type_hash) for p in publishers} - {'INVALID'}
        try:
            self.writer.add_topic(name, type_name, offered_qos_profiles=offered,
                                  type_description_hash=sorted(hashes)[0] if hashes else None)
        except BagError as e:
            self._skip(name, str(e))
            return
        self.counts[name] = 0

        def callback(data, info):
            self._record(name, data, info)
            # Take every backlog now: the executor would hand them over one message per topic per
            # wait cycle, slower than a burst arrives.
            self.drain_all()

        sub = self.node.create_subscription(
            msg_class, name, callback, self._request_qos(name, publishers), raw=True)
        self._subscriptions[name] = sub
        self._takers.append((name, sub, msg_class))
        self.node.get_logger().info(f"Subscribed to topic '{name}'")

    def _record(self, name: str, data: bytes, info) -> None:
        if self.use_sim_time:
            received = self._clock.now().nanoseconds
            if received == 0:
                return  # rosbag2 too writes nothing before the first /clock message
        else:
            # The middleware's reception time, not the time this callback runs: a Python
            # executor stall would otherwise squeeze the recorded timing.
            received = info.get('received_timestamp') or time.time_ns()
        source = info.get('source_timestamp') or received
        self.writer.write(name, data, received, source,
                          sequence=info.get('publication_sequence_number') or 0)
        self.counts[name] += 1
        self.last_message_time = time.monotonic()

    def drain_all(self) -> None:
        """Record everything queued on every subscription. The executor's remaining handlers of
        the same wait then find their queue empty and call nothing."""
        for name, sub, msg_class in self._takers:
            with sub.handle:
                while True:
                    taken = sub.handle.take_message(msg_class, True)
                    if taken is None:
                        break
                    self._record(name, taken[0], taken[1])

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())


def _parse_custom_data(items: List[str]) -> Dict[str, str]:
    out = {}
    for item in items:
        if '=' not in item:
            raise BagError(f"--custom-data expects key=value, got '{item}'")
        key, value = item.split('=', 1)
        out[key] = value
    return out


class RecorderNode(Node):
    """The recorder's node: RecorderConfig's fields declared read-only and checked (an unknown
    parameter is refused too, as the launcher refuses it); Recorder makes the subscriptions."""

    def __init__(self, name: str = DEFAULT_NODE_NAME, *, use_sim_time: bool = False):
        overrides = [Parameter('use_sim_time', value=True)] if use_sim_time else []
        super().__init__(name, parameter_overrides=overrides, start_parameter_services=False)
        RECORDER.validate({n: p.value for n, p in self._parameter_overrides.items()})
        self.config = declare_config(self, RecorderConfig, RECORDER)


def _spin(node: RecorderNode, executor, stop: threading.Event, args: argparse.Namespace) -> int:
    """run_node's loop: the bag made, recorded into until `stop` (SIGINT / SIGTERM), closed."""
    error = _check_args(args)
    if error:
        print(error, file=sys.stderr)
        return 1
    try:
        writer = BagWriter(args.output or default_bag_name(), storage_preset_profile=args.storage_preset_profile,
                           flush_interval=args.flush_interval, custom_data=_parse_custom_data(args.custom_data))
    except BagError as e:
        print(f'[ERROR] [ros2bag]: {e}', file=sys.stderr)
        return 1
    recorder = Recorder(
        node, writer, topics=args.topics, all_topics=args.all or args.all_topics,
        regex=args.regex, exclude_regex=args.exclude_regex,
        exclude_topics=args.exclude_topics, include_hidden=args.include_hidden_topics,
        discovery=not args.no_discovery, polling_interval_s=args.polling_interval / 1000.0,
        use_sim_time=args.use_sim_time)
    node.get_logger().info('Listening for topics...')
    node.get_logger().info(f'Recording to {writer.directory}...')
    context = node.context
    try:
        while not stop.is_set() and context.ok():
            before = recorder.message_count
            executor.spin_once(timeout_sec=0.1)
            if recorder.message_count != before:
                stop.wait(RECORD_BATCH_S)  # let a batch gather for the next wait (module doc)
        # Drain what is already queued or in flight, then close the file properly.
        deadline = time.monotonic() + DRAIN_MAX_S
        while context.ok() and time.monotonic() < deadline and \
                time.monotonic() - recorder.last_message_time < DRAIN_QUIET_S:
            executor.spin_once(timeout_sec=0.02)
        if context.ok():
            executor.spin_once(timeout_sec=0)
    finally:
        meta = writer.close()
        node.get_logger().info('Recording stopped')
        print(f"Recorded {meta['message_count']} message(s) on {len(recorder.counts)} "
              f'topic(s) to {writer.directory}:', flush=True)
        for name in sorted(recorder.counts):
            print(f'  {name}: {recorder.counts[name]}', flush=True)
    return 0


def _check_args(args: argparse.Namespace) -> Optional[str]:
    if args.topics and (args.all or args.all_topics):
        return 'Invalid choice: Can not specify topics and -a at the same time.'
    if args.polling_interval <= 0:
        return '--polling-interval must be positive'
    if args.output and os.path.exists(args.output):
        return f"[ERROR] [ros2bag]: Output folder '{args.output}' already exists."
    return None


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog='recorder', description='Record ROS topics to a rosbag2 MCAP bag (all topics '
        'unless topics, --regex or ROS parameters say otherwise).')
    add_record_arguments(parser)
    return parser


def run(args: argparse.Namespace, ros_args: Optional[List[str]] = None,
        defaults: Optional[argparse.Namespace] = None) -> int:
    """Record until SIGINT / SIGTERM. Returns an exit code: 2 for bad parameters or ROS arguments,
    1 for bad options or a bag that cannot be made. The options left at `defaults` (the parser's)
    are filled from the node's parameters (with_parameters)."""
    defaults = defaults if defaults is not None else _parser().parse_args([])
    return run_node(lambda: RecorderNode(args.node_name, use_sim_time=args.use_sim_time),
                    ['--ros-args', *ros_args] if ros_args else [], name='recorder',
                    spin=lambda node, executor, stop: _spin(
                        node, executor, stop, with_parameters(args, defaults, node.config)),
                    shutdown_timeout=0)


def main(argv: Optional[List[str]] = None) -> int:
    argv = list(sys.argv if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        ros_args = argv[i + 1:]
        ros_args = ros_args[:ros_args.index('--')] if '--' in ros_args else ros_args
    args = _parser().parse_args(remove_ros_args(argv)[1:])
    return run(args, ros_args)


if __name__ == '__main__':
    sys.exit(main())
