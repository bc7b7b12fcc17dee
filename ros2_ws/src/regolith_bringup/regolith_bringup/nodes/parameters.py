"""The recorder's parameters: RecorderConfig (config/recorder.yaml lists the same names and defaults),
the rules they are checked by (RECORDER: the node's and the graph launcher's check), and how they meet
the command line (`ros2 bag record`'s options of the same names: one given there wins).

Light on purpose (no rclpy): the launcher imports RECORDER and default_bag_name to check and name a
whole graph before anything starts. The player declares no parameters (its options are the command
line's only), so it has no config here.
"""

from __future__ import annotations

import argparse
import dataclasses
import time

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


def default_bag_name() -> str:
    """What `ros2 bag record` names a bag without -o: rosbag2_<date-time> in the working directory."""
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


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
