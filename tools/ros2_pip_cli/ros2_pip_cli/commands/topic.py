"""`ros2 topic list | type | info | echo | hz | pub` (Jazzy ros2topic behaviour).

echo waits for an unknown topic to appear (printing the ros2topic warning once) and then picks
a QoS compatible with the publishers found (RELIABLE / TRANSIENT_LOCAL only if all of them offer
it), so latched topics are echoed even when the message was published before echo started.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from typing import Optional

from . import Verb, add_verbs, dispatch

DESCRIPTION = 'Various topic related sub-commands'
DEFAULT_TRUNCATE_LENGTH = 128
DEFAULT_WINDOW_SIZE = 10000
ACK_WAIT = 3.0  # pub: at most this long for reliable subscribers to acknowledge before exiting
TOPIC_WAIT_EXTRA = 3.0  # info/type: extra seconds to wait for the named topic to show up


def unsigned_int(string):
    try:
        value = int(string)
    except ValueError:
        value = -1
    if value < 0:
        raise argparse.ArgumentTypeError('value must be non-negative integer')
    return value


def positive_int(string):
    try:
        value = int(string)
    except ValueError:
        value = -1
    if value <= 0:
        raise argparse.ArgumentTypeError('value must be a positive integer')
    return value


def positive_float(string):
    try:
        value = float(string)
    except ValueError:
        raise argparse.ArgumentTypeError('Expects a floating point number') from None
    if value <= 0.0:
        raise argparse.ArgumentTypeError('Value must be positive')
    return value


def nonnegative_int(string):
    value = int(string)
    if value < 0:
        raise ValueError('Value must be positive or zero')
    return value


def _expr_eval(expr):
    def eval_fn(m):
        return eval(expr)
    return eval_fn


def _wait_for_topic(node, topic: str) -> Optional[list]:
    from ..graph import get_topic_types, wait_for
    types = get_topic_types(node, topic)
    if types is None:
        wait_for(lambda: get_topic_types(node, topic) is not None, TOPIC_WAIT_EXTRA)
        types = get_topic_types(node, topic)
    return types


# --- list ------------------------------------------------------------------------------------

def _list_args(parser):
    from ..graph import add_node_arguments
    add_node_arguments(parser)
    parser.add_argument('-t', '--show-types', action='store_true',
                        help='Additionally show the topic type')
    parser.add_argument('-c', '--count-topics', '--count', action='store_true',
                        help='Only display the number of topics discovered')
    parser.add_argument('--include-hidden-topics', '-a', '--all', action='store_true',
                        help='Consider hidden topics as well')
    parser.add_argument('-v', '--verbose', action='store_true',
                        help='List full details about each topic')


def _show_topic_info(topic_info, is_publisher):
    message = ('Published' if is_publisher else 'Subscribed') + ' topics:\n'
    for name, types, pub_count, sub_count in topic_info:
        count = pub_count if is_publisher else sub_count
        if count:
            kind = 'publisher' if is_publisher else 'subscriber'
            message += f" * {name} [{', '.join(types)}] {count} {kind}{'s' if count > 1 else ''}\n"
    return message


def _list(args):
    from ..graph import CliNode, get_topic_names_and_types
    with CliNode(args) as node:
        names_and_types = get_topic_names_and_types(
            node, include_hidden_topics=args.include_hidden_topics)
        topic_info = [(n, t, node.count_publishers(n) if args.verbose else 0,
                       node.count_subscribers(n) if args.verbose else 0)
                      for n, t in names_and_types]
    if args.count_topics:
        print(len(names_and_types))
    elif names_and_types:
        if args.verbose:
            print(_show_topic_info(topic_info, is_publisher=True))
            print(_show_topic_info(topic_info, is_publisher=False))
        else:
            for name, types, _, _ in topic_info:
                print(f"{name} [{', '.join(types)}]" if args.show_types else name)


# --- type / info -------------------------------------------------------------------------------

def _type_args(parser):
    from ..graph import add_node_arguments
    add_node_arguments(parser)
    parser.add_argument('topic_name', help="Name of the ROS topic to get type (e.g. '/chatter')")
    parser.add_argument('--include-hidden-topics', '-a', '--all', action='store_true',
                        help='Consider hidden topics as well')


def _type(args):
    from ..graph import CliNode
    with CliNode(args) as node:
        types = _wait_for_topic(node, args.topic_name)
    if types is None:
        return 1
    for t in types:
        print(t)
    return 0


def _info_args(parser):
    from ..graph import add_node_arguments
    parser.add_argument('topic_name', help="Name of the ROS topic to get info (e.g. '/chatter')")
    parser.add_argument(
        '--verbose', '-v', action='store_true',
        help='Prints detailed information like the node name, node namespace, topic type, '
             'GUID and QoS Profile of the publishers and subscribers to this topic')
    add_node_arguments(parser)


def _info(args):
    from ..graph import CliNode, expand_topic
    with CliNode(args) as node:
        types = _wait_for_topic(node, args.topic_name)
        if types is None:
            return f"Unknown topic '{args.topic_name}'"
        topic = expand_topic(node, args.topic_name)
        line_end = '\n\n' if args.verbose else '\n'
        print(f'Type: {types[0] if len(types) == 1 else types}', end=line_end)
        print(f'Publisher count: {node.count_publishers(topic)}', end=line_end)
        if args.verbose:
            for info in node.get_publishers_info_by_topic(topic):
                print(info, end=line_end)
        print(f'Subscription count: {node.count_subscribers(topic)}', end=line_end)
        if args.verbose:
            for info in node.get_subscriptions_info_by_topic(topic):
                print(info, end=line_end)


# --- echo ------------------------------------------------------------------------------------

def _echo_args(parser):
    from ..graph import add_node_arguments
    from ..qos import add_qos_arguments
    add_node_arguments(parser)
    parser.add_argument('topic_name', help="Name of the ROS topic to listen to (e.g. '/chatter')")
    parser.add_argument('message_type', nargs='?',
                        help="Type of the ROS message (e.g. 'std_msgs/msg/String')")
    add_qos_arguments(parser, 'subscribe', 'sensor_data')
    parser.add_argument(
        '--csv', action='store_true',
        help='Output all recursive fields separated by commas (e.g. for plotting). If '
             '--include-message-info is also passed, the following fields are prepended: '
             'source_timestamp, received_timestamp, publication_sequence_number, '
             'reception_sequence_number.')
    parser.add_argument(
        '--field', type=str, default=None,
        help="Echo a selected field of a message. Use '.' to select sub-fields. For example, "
             'to echo the position field of a nav_msgs/msg/Odometry message: '
             "'ros2 topic echo /odom --field pose.pose.position'")
    parser.add_argument(
        '--full-length', '-f', action='store_true',
        help="Output all elements for arrays, bytes, and string with a length > "
             "'--truncate-length', by default they are truncated after '--truncate-length' "
             "elements with '...'")
    parser.add_argument(
        '--truncate-length', '-l', type=unsigned_int, default=DEFAULT_TRUNCATE_LENGTH,
        help='The length to truncate arrays, bytes, and string to (default: %d)'
             % DEFAULT_TRUNCATE_LENGTH)
    parser.add_argument('--no-arr', action='store_true', help="Don't print array fields of messages")
    parser.add_argument('--no-str', action='store_true', help="Don't print string fields of messages")
    parser.add_argument('--flow-style', action='store_true',
                        help='Print collections in the block style (not available with csv format)')
    parser.add_argument('--no-lost-messages', action='store_true',
                        help="Don't report when a message is lost")
    parser.add_argument('--raw', action='store_true', help='Echo the raw binary representation')
    parser.add_argument('--filter', dest='filter_expr',
                        help='Python expression to filter messages that are printed. Expression '
                             'can use Python builtins as well as m (the message).')
    parser.add_argument('--once', action='store_true',
                        help='Print the first message received and then exit.')
    parser.add_argument('--timeout', metavar='N', type=positive_float, default=None,
                        help='Set a timeout in seconds for waiting')
    parser.add_argument('--include-message-info', '-i', action='store_true',
                        help='Shows the associated message info.')


def _message_lost(status):
    print('A message was lost!!!\n\ttotal count change:'
          f'{status.total_count_change}\n\ttotal count: {status.total_count}', end='---\n')


def _echo(args):
    import rclpy
    import yaml
    from rclpy.task import Future

    from ..convert import message_to_csv, message_to_yaml
    from ..graph import CliNode, expand_topic, get_msg_class
    from ..interfaces import get_message_or_error
    from ..qos import choose_qos

    field = None
    if args.field is not None:
        field = [f for f in args.field.split('.') if f]
        if not field:
            raise RuntimeError(f"Invalid field value '{args.field}'")
    truncate_length = None if args.full_length else args.truncate_length
    filter_fn = _expr_eval(args.filter_expr) if args.filter_expr else None
    future = Future() if (args.once or args.timeout) else None

    def callback(msg, info=None):
        sub = msg
        if field is not None:
            for name in field:
                try:
                    sub = getattr(sub, name)
                except AttributeError as e:
                    raise RuntimeError(f"Invalid field '{'.'.join(field)}': {e}") from e
        if filter_fn is not None and not filter_fn(sub):
            return
        if future is not None and args.once:
            if future.done():
                return
            future.set_result(True)
        if not hasattr(sub, '__slots__'):  # raw bytes or a primitive field
            if args.include_message_info:
                print('---Got new message, message info:---')
                print(info)
                print('---Message data:---')
            print(sub, end='\n---\n')
            return
        if args.csv:
            text = message_to_csv(sub, truncate_length=truncate_length, no_arr=args.no_arr,
                                  no_str=args.no_str)
            if args.include_message_info:
                text = f"{','.join(str(x) for x in info.values())},{text}"
            print(text)
            return
        if args.include_message_info:
            print(yaml.dump(info), end='---\n')
        print(message_to_yaml(sub, truncate_length=truncate_length, no_arr=args.no_arr,
                              no_str=args.no_str, flow_style=args.flow_style), end='---\n')

    with CliNode(args) as node:
        topic = expand_topic(node, args.topic_name)
        if args.message_type is None:
            message_type = get_msg_class(node, args.topic_name, blocking=True)
            if message_type is None:  # interrupted while waiting
                raise KeyboardInterrupt
        else:
            message_type = get_message_or_error(args.message_type)
        qos_profile = choose_qos(node, topic, args)

        if args.timeout is not None:
            node.create_timer(args.timeout, lambda: future.done() or future.set_result(True))

        cb = (lambda msg, info: callback(msg, info)) if args.include_message_info else \
            (lambda msg: callback(msg))
        event_callbacks = None
        if not args.no_lost_messages:
            from rclpy.event_handler import SubscriptionEventCallbacks
            event_callbacks = SubscriptionEventCallbacks(message_lost=_message_lost)
        try:
            node.create_subscription(message_type, args.topic_name, cb, qos_profile,
                                     event_callbacks=event_callbacks, raw=args.raw)
        except Exception as e:
            if type(e).__name__ != 'UnsupportedEventTypeError':
                raise
            node.create_subscription(message_type, args.topic_name, cb, qos_profile,
                                     raw=args.raw)
        if future is not None:
            rclpy.spin_until_future_complete(node, future)
        else:
            rclpy.spin(node)


# --- hz --------------------------------------------------------------------------------------

def _hz_args(parser):
    from ..graph import add_node_arguments
    parser.description = (
        'Print the average receiving rate to screen.\n\nnote:\n  This rate reflects the '
        'receiving rate on subscription, which might be affected by platform resources and QoS '
        "configuration, and may not exactly match the publisher's rate.")
    parser.add_argument('topic_name', help="Name of the ROS topic to listen to (e.g. '/chatter')")
    parser.add_argument('--window', '-w', dest='window_size', type=positive_int,
                        default=DEFAULT_WINDOW_SIZE, metavar='WINDOW',
                        help='window size, in # of messages, for calculating rate '
                             '(default: %d)' % DEFAULT_WINDOW_SIZE)
    parser.add_argument('--filter', dest='filter_expr', default=None, metavar='EXPR',
                        help='only measure messages matching the specified Python expression')
    parser.add_argument('--wall-time', '--use-wtime', dest='use_wtime', default=False,
                        action='store_true',
                        help='calculates rate using wall time which can be helpful when clock '
                             'is not published during simulation')
    add_node_arguments(parser, daemon=False)


class _RateMonitor:
    """Receive times of a topic and their statistics (the algorithm of ros2topic hz)."""

    def __init__(self, node, window_size, filter_fn=None, use_wtime=False):
        self.lock = threading.Lock()
        self.window_size = window_size
        self.filter_fn = filter_fn
        self.use_wtime = use_wtime
        self.clock = node.get_clock()
        self.msg_t0 = -1
        self.msg_tn = 0
        self.last_printed_tn = 0
        self.times = []

    def _now_ns(self) -> int:
        if self.use_wtime:
            from rclpy.clock import Clock, ClockType
            return Clock(clock_type=ClockType.SYSTEM_TIME).now().nanoseconds
        return self.clock.now().nanoseconds

    def callback(self, msg):
        if self.filter_fn is not None and not self.filter_fn(msg):
            return
        with self.lock:
            curr = self._now_ns()
            if curr == 0:  # ROS time reset
                if self.times:
                    print('time has reset, resetting counters')
                    self.times = []
                return
            if self.msg_t0 < 0 or self.msg_t0 > curr:
                self.msg_t0 = curr
                self.msg_tn = curr
                self.times = []
            else:
                self.times.append(curr - self.msg_tn)
                self.msg_tn = curr
            if len(self.times) > self.window_size:
                self.times.pop(0)

    def get_hz(self):
        if not self.times:
            return None
        if self.last_printed_tn == 0:
            self.last_printed_tn = self.msg_tn
            return None
        if self.msg_tn < self.last_printed_tn + 1e9:
            return None
        with self.lock:
            times = self.times
            n = len(times)
            mean = sum(times) / n
            rate = 1.0 / mean if mean > 0.0 else 0
            std_dev = math.sqrt(sum((x - mean) ** 2 for x in times) / n)
            self.last_printed_tn = self.msg_tn
            return rate, min(times), max(times), std_dev, n

    def print_hz(self):
        ret = self.get_hz()
        if ret is None:
            return
        rate, min_delta, max_delta, std_dev, window = ret
        print('average rate: %.3f\n\tmin: %.3fs max: %.3fs std dev: %.5fs window: %s'
              % (rate * 1e9, min_delta * 1e-9, max_delta * 1e-9, std_dev * 1e-9, window))


def _hz(args):
    import rclpy
    from rclpy.qos import qos_profile_sensor_data

    from ..graph import CliNode, get_msg_class
    filter_fn = _expr_eval(args.filter_expr) if args.filter_expr else None
    with CliNode(args) as node:
        msg_class = get_msg_class(node, args.topic_name, blocking=True)
        if msg_class is None:
            return
        monitor = _RateMonitor(node, args.window_size, filter_fn, args.use_wtime)
        node.create_subscription(msg_class, args.topic_name, monitor.callback,
                                 qos_profile_sensor_data, raw=filter_fn is None)
        while rclpy.ok():
            rclpy.spin_once(node, timeout_sec=1.0)
            monitor.print_hz()


# --- pub -------------------------------------------------------------------------------------

def _pub_args(parser):
    from ..graph import add_node_arguments
    from ..qos import add_qos_arguments
    parser.add_argument('topic_name', help="Name of the ROS topic to publish to (e.g. '/chatter')")
    parser.add_argument('message_type', help="Type of the ROS message (e.g. 'std_msgs/String')")
    parser.add_argument(
        'values', nargs='?', default='{}',
        help="Values to fill the message with in YAML format (e.g. 'data: Hello World'), "
             'otherwise the message will be published with default values. '
             "You can use 'now' placeholder to get the current time and 'auto' placeholder to "
             'get a std_msgs.msg.Header with current time and empty frame_id.')
    parser.add_argument('-r', '--rate', metavar='N', type=positive_float, default=1.0,
                        help='Publishing rate in Hz (default: 1)')
    parser.add_argument('-p', '--print', metavar='N', type=int, default=1,
                        help='Only print every N-th published message (default: 1)')
    group = parser.add_mutually_exclusive_group()
    group.add_argument('-1', '--once', action='store_true', help='Publish one message and exit')
    group.add_argument('-t', '--times', type=nonnegative_int, default=0,
                       help='Publish this number of times and then exit')
    parser.add_argument(
        '-w', '--wait-matching-subscriptions', type=nonnegative_int, default=None,
        help='Wait until finding the specified number of matching subscriptions. Defaults to 1 '
             'when using "-1"/"--once"/"--times", otherwise defaults to 0.')
    parser.add_argument(
        '--max-wait-time-secs', type=positive_float, default=None,
        help='This sets the maximum wait time in seconds if --wait-matching-subscriptions is '
             'set. By default, this flag is not set meaning the subscriber will wait endlessly.')
    parser.add_argument('--keep-alive', metavar='N', type=positive_float, default=0.1,
                        help='Keep publishing node alive for N seconds after the last msg '
                             '(default: 0.1)')
    parser.add_argument('-n', '--node-name', help='Name of the created publishing node')
    add_qos_arguments(parser, 'publish', 'default')
    add_node_arguments(parser, daemon=False)


def _pub(args):
    import rclpy
    import yaml
    from rclpy.duration import Duration
    from rclpy.qos import ReliabilityPolicy

    from ..convert import set_message_fields
    from ..graph import CliNode
    from ..interfaces import get_message_or_error
    from ..qos import profile_from_args

    qos_profile = profile_from_args(args)
    times = 1 if args.once else args.times
    wait_matching = (args.wait_matching_subscriptions
                     if args.wait_matching_subscriptions is not None else int(times != 0))
    if args.wait_matching_subscriptions is None and args.max_wait_time_secs is not None:
        return '--max-wait-time-secs option is only effective with --wait-matching-subscriptions'

    msg_module = get_message_or_error(args.message_type)
    try:
        values = yaml.safe_load(args.values)
    except yaml.YAMLError:
        return 'The passed value needs to be in YAML string or a dictionary'
    if not isinstance(values, dict):
        return 'The passed value needs to be a dictionary in YAML format'

    with CliNode(args, node_name=args.node_name, discover=False) as node:
        pub = node.create_publisher(msg_module, args.topic_name, qos_profile)
        waited = 0.0
        ticks = 0
        while pub.get_subscription_count() < wait_matching:
            if not ticks:
                print(f'Waiting for at least {wait_matching} matching subscription(s)...')
            if args.max_wait_time_secs is not None and args.max_wait_time_secs <= waited:
                return (f'Timed out waiting for subscribers: Expected {wait_matching} subcribers '
                        f'but only got {pub.get_subscription_count()} subscribers')
            ticks = (ticks + 1) % 10
            time.sleep(0.1)
            waited += 0.1

        msg = msg_module()
        try:
            stamp_setters = set_message_fields(msg, values, expand_header_auto=True,
                                               expand_time_now=True)
        except Exception as e:
            return f'Failed to populate field: {e}'
        print('publisher: beginning loop')
        count = 0

        def publish_once():
            nonlocal count
            stamp = node.get_clock().now().to_msg()
            for setter in stamp_setters:
                setter(stamp)
            count += 1
            if args.print and count % args.print == 0:
                print('publishing #%d: %r\n' % (count, msg))
            pub.publish(msg)

        publish_once()
        if times != 1:
            timer = node.create_timer(1.0 / args.rate, publish_once)
            while rclpy.ok() and (times == 0 or count < times):
                rclpy.spin_once(node)
            node.destroy_timer(timer)
        if qos_profile.reliability == ReliabilityPolicy.RELIABLE:
            # A subscriber may match this publisher later than this publisher matched it
            # (discovery is not symmetric); give reliable subscribers time to acknowledge.
            pub.wait_for_all_acked(Duration(seconds=ACK_WAIT))
        time.sleep(args.keep_alive)


VERBS = [
    Verb('echo', 'Output messages from a topic', _echo_args, _echo),
    Verb('hz', 'Print the average receiving rate to screen', _hz_args, _hz),
    Verb('info', 'Print information about a topic', _info_args, _info),
    Verb('list', 'Output a list of available topics', _list_args, _list),
    Verb('pub', 'Publish a message to a topic', _pub_args, _pub),
    Verb('type', 'Print a topic\'s type', _type_args, _type),
]


def add_arguments(parser, cli_name):
    add_verbs(parser, cli_name, VERBS)


def main(*, parser, args):
    return dispatch(args)
