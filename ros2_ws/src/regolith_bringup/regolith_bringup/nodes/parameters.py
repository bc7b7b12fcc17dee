"""The recorder's parameters: RecorderConfig (config/recorder.yaml lists the same names and defaults),
the rules they are checked by (RECORDER: the node's and the graph launcher's check), and the command
line (`ros2 bag record`'s options, add_record_arguments) they meet: an option given there wins over the
parameter of the same name. The Foxglove bridge's: FoxgloveBridgeConfig and FOXGLOVE_BRIDGE
(config/foxglove_bridge.yaml).

Light on purpose (no rclpy): the launcher imports RECORDER to check a whole graph before anything
starts; the options as a whole (check_options) and the bag's default name are
regolith_bringup.recording's. The player declares no parameters (its options are the command line's
only), so it has no config here.
"""

from __future__ import annotations

import argparse
import dataclasses

from regolith_bringup.bag.writer import STORAGE_PRESETS
from regolith_ros.parameters import (
    Check,
    Choice,
    Flag,
    Items,
    NodeRules,
    Number,
    Text,
    config_values,
    new_directory,
    positive,
    regex,
)

DEFAULT_POLLING_MS = 100  # rosbag2's default --polling-interval
DEFAULT_NODE_NAME = 'rosbag2_recorder'


@dataclasses.dataclass(frozen=True)
class RecorderConfig:
    """The recorder node's parameters, one per field, each the counterpart of the `ros2 bag record`
    option of the same name (add_record_arguments says what it does); the defaults are the options'."""

    output: str = ''  # '' = rosbag2_<date-time> in the working directory
    topics: tuple[str, ...] = ()
    all_topics: bool = False
    all: bool = False
    regex: str = ''
    exclude_regex: str = ''
    exclude_topics: tuple[str, ...] = ()
    include_hidden_topics: bool = False
    no_discovery: bool = False
    polling_interval: int = DEFAULT_POLLING_MS  # ms between graph polls for new topics
    storage_preset_profile: str = 'none'
    flush_interval: float = 1.0  # s: the chunk in progress written out at least this often
    custom_data: tuple[str, ...] = ()  # key=value strings, into metadata.yaml


def _custom_data(value):
    return Items(Text(r'[^=]+=.*', 'key=value'))(value)


_topics = Items(Text(r'\S+', 'a topic name'), what='a list of topic names')
# every field's rule, checked before any file is made
RECORDER = NodeRules('recorder', {
    'output': new_directory,
    'topics': _topics,
    'all_topics': Flag(),
    'all': Flag(),
    'regex': regex,
    'exclude_regex': regex,
    'exclude_topics': _topics,
    'include_hidden_topics': Flag(),
    'no_discovery': Flag(),
    'polling_interval': Number(1, integer=True, note='ms'),
    'storage_preset_profile': Choice(*STORAGE_PRESETS),
    'flush_interval': positive,
    'custom_data': Check(_custom_data, 'a list of key=value strings'),
})


@dataclasses.dataclass(frozen=True)
class FoxgloveBridgeConfig:
    """The Foxglove bridge's parameters (nodes/foxglove_bridge.py)."""

    port: int = 8765  # WebSocket port; 0 = any free port (the one bound is logged)
    address: str = "127.0.0.1"  # the interface to listen on (0.0.0.0: every one, other hosts too)
    topics: tuple[str, ...] = ()  # topics to serve; none: every topic (hidden ones aside)
    exclude_regex: str = ""  # ... but not those this regular expression finds
    tf_rate: float = 50.0  # Hz: the most the arm's frames are sent (from /joint_states, 250 Hz)
    backlog: int = 256  # messages queued per client; a slower client loses its oldest
    polling_interval: int = 500  # ms between looks at the graph for new topics


FOXGLOVE_BRIDGE = NodeRules('foxglove_bridge', {
    'port': Number(0, 65535, integer=True, note='0: any free port'),
    'address': Text(r'\S+', 'a host name or IP address'),
    'topics': _topics,
    'exclude_regex': regex,
    'tf_rate': positive,
    'backlog': Number(1, integer=True),
    'polling_interval': Number(1, integer=True, note='ms'),
})


def with_parameters(args: argparse.Namespace, defaults: argparse.Namespace,
                    config: RecorderConfig) -> argparse.Namespace:
    """The command line's options, each one left at its default replaced by the parameter of the same
    name (a params file, the graph launcher's); '' items of a list and an output of '' count as unset."""
    out = argparse.Namespace(**vars(args))
    for name, value in config_values(config).items():
        if getattr(args, name) != getattr(defaults, name):
            continue  # the command line chose
        if isinstance(value, list):
            value = [str(v) for v in value if v]
        elif name == 'output' and value == '':
            continue
        setattr(out, name, value)
    return out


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
