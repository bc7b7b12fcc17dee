"""Player node: replays a rosbag2 MCAP bag (what `ros2 bag play` does).

Usage (same options as `ros2 bag play`, see add_play_arguments)::

    ros2 run regolith_bringup player runs/episode_0001 [--rate 2] [--clock] [--loop]

Messages are published pre-serialized (the recorded CDR bytes, never deserialized), in
receive-time order, at their recorded receive-time spacing divided by --rate. Each topic is
offered with the QoS its original publishers offered (rosbag2's adapt_offer_to_recorded_offers);
only the history depth is changed, see _offer_qos(). With --clock the player publishes
rosgraph_msgs/Clock on /clock with the bag's time at the playback position. Playback exits at
the end of the bag unless --loop.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys
import threading
import time
from typing import Dict, List, Optional

from regolith_bringup.bag import BagCorruptError, BagError, BagReader
from regolith_bringup.bag import qos as bag_qos
from regolith_ros.run import run_node

DEFAULT_NODE_NAME = 'rosbag2_player'
VOLATILE_MIN_DEPTH = 1000    # keep-last depth offered for volatile topics (see _offer_qos)
DEFAULT_ACK_WAIT_MS = 3000   # wait this long at the end for reliable subscribers to acknowledge
_COMPAT_KEYS = ('reliability', 'durability', 'deadline', 'liveliness',
                'liveliness_lease_duration')


def positive_float(arg: str) -> float:
    value = float(arg)
    if value <= 0:
        raise argparse.ArgumentTypeError(f'Value {value} is less than or equal to zero.')
    return value


def nonnegative_float(arg: str) -> float:
    value = float(arg)
    if value < 0:
        raise argparse.ArgumentTypeError(f'Value {value} is less than zero.')
    return value


def add_play_arguments(parser: argparse.ArgumentParser) -> None:
    """The options of Jazzy's `ros2 bag play` that this player implements."""
    parser.add_argument('bag_path', help='Bag to open')
    parser.add_argument('-s', '--storage', default='mcap', choices=['mcap'],
                        help="Storage implementation of bag. Only 'mcap' here.")
    parser.add_argument('-r', '--rate', type=positive_float, default=1.0,
                        help='rate at which to play back messages. Valid range > 0.0.')
    parser.add_argument('--topics', type=str, default=[], nargs='+',
                        help='Space-delimited list of topics to play.')
    parser.add_argument('-e', '--regex', default='',
                        help='Play only topics matches with regular expression.')
    parser.add_argument('-x', '--exclude-regex', default='',
                        help='regular expressions to exclude topics from replay.')
    parser.add_argument('--exclude-topics', type=str, default=[], nargs='+',
                        help='Space-delimited list of topics not to play.')
    parser.add_argument('-l', '--loop', action='store_true',
                        help='enables loop playback when playing a bagfile: it starts back at '
                             'the beginning on reaching the end and plays indefinitely.')
    parser.add_argument('-m', '--remap', default=[], nargs='+',
                        help='list of topics to be remapped: in the form '
                             '"old_topic1:=new_topic1 old_topic2:=new_topic2 etc." ')
    parser.add_argument('--clock', type=positive_float, nargs='?', const=40, default=0,
                        help='Publish to /clock at a specific frequency in Hz, to act as a ROS '
                             'Time Source. Value must be positive. Defaults to not publishing.')
    parser.add_argument('-d', '--delay', type=nonnegative_float, default=0.0,
                        help='Sleep duration before play (each loop), in seconds. Negative '
                             'durations invalid.')
    parser.add_argument('--playback-duration', type=float, default=-1.0,
                        help='Playback duration, in seconds. Negative durations mark an '
                             'infinite playback. Default is -1.0.')
    parser.add_argument('--start-offset', type=nonnegative_float, default=0.0,
                        help='Start the playback player this many seconds into the bag file.')
    parser.add_argument('--wait-for-all-acked', type=int, default=-1, metavar='TIMEOUT',
                        help='Wait until all published messages are acknowledged by all '
                             'subscribers or until the timeout elapses in millisecond before '
                             'play is terminated. 0 means wait forever. Default here: '
                             f'{DEFAULT_ACK_WAIT_MS} ms (only reliable publishers).')
    parser.add_argument('--disable-keyboard-controls', action='store_true',
                        help='disables keyboard controls for playback (there are none here)')
    parser.add_argument('--node-name', default=DEFAULT_NODE_NAME,
                        help='(regolith) Name of the player node. Default: %(default)s.')
    parser.add_argument('--wait-for-subscriptions', type=nonnegative_float, default=0.0,
                        metavar='SECONDS',
                        help='(regolith) Before playing, wait up to SECONDS until every '
                             'played topic has a matched subscription (default: do not wait).')


def _message_class(type_name: str):
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


def _offer_qos(profiles: List[dict]):
    """rosbag2's adapt_offer_to_recorded_offers: the recorded offer when all publishers offered
    the same (compatibility-relevant) policies, else the default offer. History is not part of
    QoS compatibility, so the depth is chosen for delivery: volatile topics get at least
    VOLATILE_MIN_DEPTH, so that a recorded burst is not overwritten in the publisher's history
    before a reliable subscriber has acknowledged it;
    latched (transient local) topics keep their recorded depth so late joiners get only what
    the original publisher would have kept."""
    profiles = [bag_qos.profile_from_stored(p) for p in profiles]
    if profiles and all(all(p[k] == profiles[0][k] for k in _COMPAT_KEYS) for p in profiles):
        chosen = dict(profiles[0])
    else:
        chosen = bag_qos.make_profile()
    if chosen['durability'] == 'transient_local':
        return bag_qos.profile_to_rclpy(chosen, min_depth=1)
    return bag_qos.profile_to_rclpy(chosen, min_depth=VOLATILE_MIN_DEPTH)


def _parse_remaps(items: List[str]) -> Dict[str, str]:
    out = {}
    for item in items:
        if ':=' not in item:
            raise BagError(f"invalid remap rule '{item}' (expected old_topic:=new_topic)")
        old, new = item.split(':=', 1)
        out[old] = new
    return out


class Player:
    """Publishes a bag's messages with their original timing. play() blocks until done."""

    def __init__(self, node, reader: BagReader, *, rate: float = 1.0,
                 topics: Optional[List[str]] = None, regex: str = '', exclude_regex: str = '',
                 exclude_topics: Optional[List[str]] = None, loop: bool = False,
                 clock_hz: float = 0.0, delay: float = 0.0, start_offset: float = 0.0,
                 playback_duration: float = -1.0, remap: Optional[Dict[str, str]] = None,
                 stop_event: Optional[threading.Event] = None):
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock
        self.node, self.reader, self.rate, self.loop = node, reader, rate, loop
        self.delay, self.start_offset, self.playback_duration = delay, start_offset, \
            playback_duration
        self.stop_event = stop_event or threading.Event()
        self.published = 0
        remap = remap or {}
        include = re.compile(regex) if regex else None
        exclude = re.compile(exclude_regex) if exclude_regex else None
        self.publishers = {}
        for name, info in reader.topics.items():
            if topics and name not in topics:
                continue
            if include is not None and not topics and not include.search(name):
                continue
            if exclude is not None and exclude.search(name):
                continue
            if exclude_topics and name in exclude_topics:
                continue
            try:
                msg_class = _message_class(info.type)
            except (ImportError, AttributeError, ValueError) as e:
                node.get_logger().error(f"Ignoring topic '{name}': cannot import its type "
                                        f"'{info.type}' ({e})")
                continue
            self.publishers[name] = node.create_publisher(
                msg_class, remap.get(name, name), _offer_qos(info.offered_qos_profiles))
        self._clock_msg = Clock()
        self._clock_pub = None
        self._clock_period = 0.0
        if clock_hz > 0:
            # rclcpp::ClockQoS: best effort, so any /clock subscriber matches it
            self._clock_pub = node.create_publisher(
                Clock, '/clock', QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
            self._clock_period = 1.0 / clock_hz

    def wait_for_subscriptions(self, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while not self.stop_event.is_set():
            if all(p.get_subscription_count() > 0 for p in self.publishers.values()):
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.05)
        return False

    def _publish_clock(self, bag_ns: int) -> None:
        self._clock_msg.clock.sec = bag_ns // 1_000_000_000
        self._clock_msg.clock.nanosec = bag_ns % 1_000_000_000
        self._clock_pub.publish(self._clock_msg)

    def _wait_until(self, target: float, t0: float, bag_t0: int, next_clock: List[float]) -> bool:
        """Sleep until monotonic time `target`, publishing /clock on time. False if stopped."""
        while True:
            if self.stop_event.is_set():
                return False
            now = time.monotonic()
            if self._clock_pub is not None and now >= next_clock[0]:
                # the playback position never runs ahead of the next message still to go out,
                # so a late (loaded) process cannot publish a time past the bag's end
                self._publish_clock(bag_t0 + int((min(now, target) - t0) * self.rate * 1e9))
                next_clock[0] += self._clock_period
                if next_clock[0] < now:  # fell behind: do not burst to catch up
                    next_clock[0] = now + self._clock_period
                continue
            wake = target if self._clock_pub is None else min(target, next_clock[0])
            if now >= target:
                return True
            time.sleep(min(wake - now, 0.1))

    def play_once(self) -> bool:
        """One pass over the bag. False if stopped."""
        if self.delay > 0:
            end = time.monotonic() + self.delay
            while time.monotonic() < end:
                if self.stop_event.wait(min(0.1, end - time.monotonic())):
                    return False
        start_ns = self.reader.start_time + int(self.start_offset * 1e9)
        end_ns = None if self.playback_duration < 0 else \
            start_ns + int(self.playback_duration * 1e9)
        t0 = time.monotonic()
        next_clock = [t0]
        for msg in self.reader.messages(list(self.publishers), order='log_time'):
            if msg.log_time < start_ns:
                continue
            if end_ns is not None and msg.log_time > end_ns:
                break
            # a message older than the previous one (out-of-order file) goes out at once
            target = t0 + max(0, msg.log_time - start_ns) / 1e9 / self.rate
            if not self._wait_until(target, t0, start_ns, next_clock):
                return False
            self.publishers[msg.topic].publish(msg.data)
            self.published += 1
        return True

    def play(self) -> int:
        while self.play_once() and self.loop:
            pass
        return self.published

    def wait_for_acks(self, timeout_ms: int) -> None:
        from rclpy.duration import Duration
        from rclpy.qos import ReliabilityPolicy
        for pub in self.publishers.values():
            if pub.qos_profile.reliability != ReliabilityPolicy.RELIABLE:
                continue
            if timeout_ms == 0:
                while not self.stop_event.is_set() and \
                        not pub.wait_for_all_acked(Duration(seconds=1)):
                    pass
            else:
                pub.wait_for_all_acked(Duration(nanoseconds=int(timeout_ms * 1e6)))


def _play(node, reader: BagReader, remap: Dict[str, str], args: argparse.Namespace,
          stop: threading.Event) -> int:
    """run_node's loop: the bag played once (or until `stop` with --loop), its acknowledgements awaited."""
    player = Player(
        node, reader, rate=args.rate, topics=args.topics, regex=args.regex,
        exclude_regex=args.exclude_regex, exclude_topics=args.exclude_topics,
        loop=args.loop, clock_hz=args.clock, delay=args.delay,
        start_offset=args.start_offset, playback_duration=args.playback_duration,
        remap=remap, stop_event=stop)
    if args.wait_for_subscriptions > 0 and not player.wait_for_subscriptions(args.wait_for_subscriptions):
        node.get_logger().warning(
            f'not every topic has a subscriber after {args.wait_for_subscriptions} s; playing anyway')
    try:
        player.play()
    except BagCorruptError as e:
        player.wait_for_acks(DEFAULT_ACK_WAIT_MS)
        print(f'[ERROR] [ros2bag]: {e}', file=sys.stderr)
        return 1
    player.wait_for_acks(DEFAULT_ACK_WAIT_MS if args.wait_for_all_acked < 0 else args.wait_for_all_acked)
    node.get_logger().info(f'Played {player.published} message(s)')
    return 0


def run(args: argparse.Namespace, ros_args: Optional[List[str]] = None) -> int:
    """Play a bag until its end (or forever with --loop, until SIGINT / SIGTERM). Exit code 1 for a
    bag that cannot be read (before any node exists) or turns out damaged, 2 for bad ROS arguments."""
    from rclpy.node import Node

    try:
        reader = BagReader(args.bag_path)
        remap = _parse_remaps(args.remap)
        _ = reader.topics  # reads metadata now, so a broken bag fails before any node exists
    except BagError as e:
        print(f'[ERROR] [ros2bag]: {e}', file=sys.stderr)
        return 1
    return run_node(lambda: Node(args.node_name, start_parameter_services=False),
                    ['--ros-args', *ros_args] if ros_args else [], name='player',
                    spin=lambda node, executor, stop: _play(node, reader, remap, args, stop), shutdown_timeout=0)


def main(argv: Optional[List[str]] = None) -> int:
    from rclpy.utilities import remove_ros_args
    argv = list(sys.argv if argv is None else argv)
    ros_args = []
    if '--ros-args' in argv:
        ros_args = argv[argv.index('--ros-args') + 1:]
        ros_args = ros_args[:ros_args.index('--')] if '--' in ros_args else ros_args
    parser = argparse.ArgumentParser(prog='player',
                                     description='Play back ROS data from a bag.')
    add_play_arguments(parser)
    return run(parser.parse_args(remove_ros_args(argv)[1:]), ros_args)


if __name__ == '__main__':
    sys.exit(main())
