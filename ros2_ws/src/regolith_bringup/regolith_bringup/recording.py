"""What the recorder records and how it writes it, without ROS (the recorder node only moves the
graph's topics and the serialized messages in and out).

TopicSelection: which topic names `ros2 bag record`'s options choose (explicit topics, --all, --regex,
the exclusions, hidden topics). request_qos: the subscription that matches every publisher of a topic
(rosbag2's Rosbag2QoS::adapt_request_to_offers). Recording: one bag's topics and messages; which topic
to subscribe to once its publishers are known, which to skip and why, and each message's log time,
publish time and sequence number. record_until and drain: the node's loop, over its executor's
spin_once (batched waits while recording; at the end, what is still queued).
"""

from __future__ import annotations

import argparse
import importlib
import os
import re
import time
from dataclasses import dataclass
from typing import Callable, Dict, Iterable, List, Optional, Sequence, Tuple

from regolith_bringup.bag import BagError, BagWriter


# `ros2 bag record`'s options as a whole (the option table: nodes/parameters.py, which imports these)
def default_bag_name() -> str:
    """What `ros2 bag record` names a bag without -o: rosbag2_<date-time> in the working directory."""
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')


def check_options(args: argparse.Namespace) -> Optional[str]:
    """What is wrong with the options as a whole (ros2bag's words), or None."""
    if args.topics and (args.all or args.all_topics):
        return 'Invalid choice: Can not specify topics and -a at the same time.'
    if args.polling_interval <= 0:
        return '--polling-interval must be positive'
    if args.output and os.path.exists(args.output):
        return f"[ERROR] [ros2bag]: Output folder '{args.output}' already exists."
    return None


def parse_custom_data(items: List[str]) -> Dict[str, str]:
    """--custom-data's key=value strings as a mapping (the last of a key wins). Raises BagError."""
    out = {}
    for item in items:
        if '=' not in item:
            raise BagError(f"--custom-data expects key=value, got '{item}'")
        key, value = item.split('=', 1)
        out[key] = value
    return out


def is_hidden(name: str) -> bool:
    """A topic of the ROS implementation: a part of its name starts with '_'."""
    return any(part.startswith('_') for part in name.split('/') if part)


RECORD_BATCH_S = 0.05       # pause after a wait that recorded something (record_until): 50 ms of the
                            # fastest topic (250 Hz) is 13 messages, well inside the node's reader
                            # queues (1000); at 10 ms the waits were still most of the recorder's CPU
DRAIN_QUIET_S = 0.2         # at shutdown: stop once nothing has arrived for this long ...
DRAIN_MAX_S = 2.0           # ... or after this long


def message_class(type_name: str):
    """'pkg/msg/Type' -> the Python message class (ImportError, AttributeError or ValueError if none)."""
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class TopicSelection:
    """The topics `ros2 bag record` records. Names are fully qualified (the node expands relative
    ones); an explicit topic is recorded even if hidden; exclusions win over everything; with no
    topic and no regex, every topic is recorded."""

    @classmethod
    def from_options(cls, args, expand: Callable[[str], str] = lambda name: name) -> 'TopicSelection':
        """The selection of the recorder's options (add_record_arguments); expand(name) qualifies a
        relative topic name (the node's namespace)."""
        return cls([expand(t) for t in args.topics], all_topics=args.all or args.all_topics, regex=args.regex,
                   exclude_regex=args.exclude_regex, exclude_topics=[expand(t) for t in args.exclude_topics],
                   include_hidden=args.include_hidden_topics)

    def __init__(self, topics: Sequence[str] = (), *, all_topics: bool = False, regex: str = '',
                 exclude_regex: str = '', exclude_topics: Sequence[str] = (), include_hidden: bool = False):
        self.explicit = list(topics)
        self.all_topics = all_topics or (not self.explicit and not regex)
        self.regex = re.compile(regex) if regex else None
        self.exclude_regex = re.compile(exclude_regex) if exclude_regex else None
        self.exclude_topics = set(exclude_topics)
        self.include_hidden = include_hidden

    def wanted(self, name: str) -> bool:
        if name in self.exclude_topics:
            return False
        if self.exclude_regex is not None and self.exclude_regex.search(name):
            return False
        if name in self.explicit:
            return True
        if not self.include_hidden and is_hidden(name):
            return False
        if self.all_topics:
            return True
        return self.regex is not None and self.regex.search(name) is not None


@dataclass(frozen=True)
class QosRequest:
    reliable: bool  # else best effort
    transient_local: bool  # else volatile
    warnings: Tuple[str, ...] = ()


def request_qos(name: str, offers: Sequence[dict]) -> QosRequest:
    """rosbag2's adapt_request_to_offers over the publishers' offered profiles (bag.qos dicts):
    reliable / transient local only when every publisher offers it, so that the subscription
    matches all of them (latched messages published before the recorder came are then recorded)."""
    n = len(offers)
    reliable = sum(p['reliability'] == 'reliable' for p in offers)
    transient = sum(p['durability'] == 'transient_local' for p in offers)
    warnings = []
    if 0 < reliable < n:
        warnings.append(f'Some, but not all, publishers on topic "{name}" are offering RELIABLE. '
                        'Falling back to BEST_EFFORT as it will connect to all publishers. '
                        'Some messages from Reliable publishers could be dropped.')
    if 0 < transient < n:
        warnings.append(f'Some, but not all, publishers on topic "{name}" are offering TRANSIENT_LOCAL. '
                        'Falling back to VOLATILE as it will connect to all publishers. '
                        'Previously-published latched messages will not be retrieved.')
    return QosRequest(reliable == n, transient == n, tuple(warnings))


class Recording:
    """One bag's topics and messages. `writer` is a BagWriter (or anything with its add_topic and
    write); `warn(text)` reports a topic that is not recorded. Single-threaded, like the node."""

    def __init__(self, writer, selection: TopicSelection, *, use_sim_time: bool = False,
                 warn: Callable[[str], None] = print, monotonic: Callable[[], float] = time.monotonic,
                 wall_ns: Callable[[], int] = time.time_ns):
        self.writer, self.selection, self.use_sim_time = writer, selection, use_sim_time
        self.warn, self.monotonic, self.wall_ns = warn, monotonic, wall_ns
        self.counts: Dict[str, int] = {}  # recorded topic -> messages written
        self.skipped: Dict[str, str] = {}  # topic -> why it is not recorded
        self.last_message_time = monotonic()

    def candidates(self, topics: Iterable[Tuple[str, List[str]]]) -> List[Tuple[str, str]]:
        """Of the graph's (name, types), the (name, type) pairs to look at the publishers of: wanted,
        not recorded or skipped yet, and of one type (a topic of several is skipped)."""
        out = []
        for name, types in topics:
            if name in self.counts or name in self.skipped or not self.selection.wanted(name):
                continue
            if len(types) != 1:
                self.skip(name, f"topic '{name}' has more than one type ({', '.join(types)})")
                continue
            out.append((name, types[0]))
        return out

    def skip(self, name: str, reason: str) -> None:
        self.skipped[name] = reason
        self.warn(f'{reason}; not recording it')

    def add(self, name: str, type_name: str, offers: Sequence[dict], type_hashes: Iterable[str]) -> bool:
        """The topic into the bag with its publishers' offered QoS and type hash (the first of
        theirs; 'INVALID' is none). False (and skipped) if the bag refuses it: subscribe only on True."""
        hashes = sorted(set(type_hashes) - {'INVALID'})
        try:
            self.writer.add_topic(name, type_name, offered_qos_profiles=list(offers),
                                  type_description_hash=hashes[0] if hashes else None)
        except BagError as e:
            self.skip(name, str(e))
            return False
        self.counts[name] = 0
        return True

    def record(self, name: str, data: bytes, *, received_ns: int = 0, source_ns: int = 0, sequence: int = 0,
               sim_now_ns: Optional[int] = None) -> bool:
        """One serialized message. Its log time is the middleware's reception time (a Python stall
        would otherwise squeeze the recorded timing; the wall clock if it has none), or with
        use_sim_time the sim time now, and nothing is written before the first /clock (sim time 0),
        as rosbag2 does; its publish time is the publisher's source time (else the log time)."""
        if self.use_sim_time:
            received = int(sim_now_ns or 0)
            if received == 0:
                return False
        else:
            received = received_ns or self.wall_ns()
        self.writer.write(name, data, received, source_ns or received, sequence=sequence or 0)
        self.counts[name] += 1
        self.last_message_time = self.monotonic()
        return True

    def record_taken(self, name: str, data: bytes, info: dict, sim_now_ns: Optional[int] = None) -> bool:
        """record() of a message as rclpy takes it: its bytes and the middleware's message info."""
        return self.record(name, data, received_ns=info.get('received_timestamp') or 0,
                           source_ns=info.get('source_timestamp') or 0,
                           sequence=info.get('publication_sequence_number') or 0, sim_now_ns=sim_now_ns)

    def summary(self, meta: dict, directory: str) -> List[str]:
        """The lines printed at the end: the bag's total and each topic's count."""
        return ([f"Recorded {meta['message_count']} message(s) on {len(self.counts)} topic(s) to {directory}:"]
                + [f'  {name}: {self.counts[name]}' for name in sorted(self.counts)])

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    def quiet_for(self) -> float:
        """Seconds since the last message was written (or since the recording began)."""
        return self.monotonic() - self.last_message_time


def open_bag(args) -> Tuple[Optional[BagWriter], Optional[str]]:
    """The bag the recorder's options (add_record_arguments) ask for: (writer, None), or (None, the
    error to print) for bad options or a bag that cannot be made."""
    error = check_options(args)
    if error:
        return None, error
    try:
        return BagWriter(args.output or default_bag_name(), storage_preset_profile=args.storage_preset_profile,
                         flush_interval=args.flush_interval, custom_data=parse_custom_data(args.custom_data)), None
    except BagError as e:
        return None, f'[ERROR] [ros2bag]: {e}'


def record_until(recording: Recording, spin_once: Callable[[float], None], stop, ok: Callable[[], bool]) -> None:
    """Spin until stop (a threading.Event) is set or ok() is False. After a wait that recorded
    something, pause RECORD_BATCH_S before the next, so that one wait takes a batch: rclpy's executor
    spends about half a millisecond of Python building each wait set, which one wait per message (1500
    per second in the default graph) made most of the recorder's CPU."""
    while not stop.is_set() and ok():
        before = recording.message_count
        spin_once(0.1)
        if recording.message_count != before:
            stop.wait(RECORD_BATCH_S)


def drain(recording: Recording, spin_once: Callable[[float], None], ok: Callable[[], bool]) -> None:
    """At shutdown: take what is already queued or in flight, until nothing has come for
    DRAIN_QUIET_S (or DRAIN_MAX_S have passed), then once more without waiting."""
    deadline = recording.monotonic() + DRAIN_MAX_S
    while ok() and recording.monotonic() < deadline and recording.quiet_for() < DRAIN_QUIET_S:
        spin_once(0.02)
    if ok():
        spin_once(0)
