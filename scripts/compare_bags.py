#!/usr/bin/env python3
"""Are two rosbag2 MCAP bags the same run? Compares every topic's message count and payloads.

A restructuring that promises "behaviour unchanged" proves it on a lockstep bag (its payloads are
bit-reproducible on one CPU): record one before and one after, then

    python scripts/compare_bags.py runs/before/bag runs/after/bag [--ignore /new_topic ...]

prints one line a topic (count, sha256 of its serialized payloads in log order, same or differs)
and exits 0 when every topic present in either bag (less --ignore) has identical payloads, 1 when
one differs, 2 on bad input. Log and publish times are not compared (wall-clock dependent).
Where the bytes of a topic differ but its counts match, its messages are decoded (mcap_ros2) and
compared field by field: CDR's alignment padding is left unset by Fast CDR, so equal messages can
serialize to different bytes ("same decoded" then; it counts as the same).
"""

from __future__ import annotations

import argparse
import hashlib
import sys
from pathlib import Path

from mcap.exceptions import McapError
from mcap.reader import make_reader


def mcap_files(bag: Path) -> list[Path]:
    """A bag folder's .mcap files in name order (or the one file given)."""
    files = sorted(bag.glob('*.mcap')) if bag.is_dir() else [bag]
    if not files:
        raise FileNotFoundError(f'no .mcap file in {bag}')
    return files


def topic_digests(bag: Path) -> dict[str, tuple[int, str]]:
    """{topic: (message count, sha256 over its payloads)} of every .mcap file of a bag folder."""
    files = mcap_files(bag)
    hashes: dict[str, hashlib._Hash] = {}
    counts: dict[str, int] = {}
    for path in files:
        with open(path, 'rb') as stream:
            for _, channel, message in make_reader(stream).iter_messages(log_time_order=True):
                h = hashes.setdefault(channel.topic, hashlib.sha256())
                h.update(len(message.data).to_bytes(8, 'little'))
                h.update(message.data)
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return {t: (counts[t], hashes[t].hexdigest()) for t in hashes}


def fields(value):
    """A decoded message as nested tuples of (field, value), exactly comparable (NaN equal to NaN)."""
    slots = getattr(type(value), '__slots__', None)
    if slots:
        return tuple((name, fields(getattr(value, name))) for name in slots)
    if isinstance(value, (list, tuple)):
        return tuple(fields(v) for v in value)
    if isinstance(value, float) and value != value:
        return 'NaN'
    return value


def decoded(bag: Path, topic: str) -> list:
    """The topic's messages decoded, in log order, each as its fields (every one, recursively)."""
    from mcap_ros2.reader import read_ros2_messages

    return [fields(m.ros_msg) for path in mcap_files(bag)
            for m in read_ros2_messages(str(path), topics=[topic], log_time_order=True)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('before', type=Path)
    ap.add_argument('after', type=Path)
    ap.add_argument('--ignore', action='append', default=[], help='a topic to leave out (repeatable)')
    args = ap.parse_args(argv)
    try:
        a, b = topic_digests(args.before), topic_digests(args.after)
    except (OSError, ValueError, McapError) as exc:  # a missing or corrupt file
        print(f'compare_bags: {exc}', file=sys.stderr)
        return 2
    same = True
    for topic in sorted(set(a) | set(b)):
        if topic in args.ignore:
            print(f'{topic}: ignored')
            continue
        ca, ha = a.get(topic, (0, '-'))
        cb, hb = b.get(topic, (0, '-'))
        verdict = 'same' if ca == cb and ha == hb else 'DIFFERS'
        if verdict == 'DIFFERS' and ca == cb:
            try:
                if decoded(args.before, topic) == decoded(args.after, topic):
                    verdict = 'same decoded (bytes differ: padding)'
            except Exception as exc:  # noqa: BLE001 (no schema, a type mcap_ros2 cannot decode): it differs
                print(f'{topic}: cannot decode ({exc})', file=sys.stderr)
        same &= verdict != 'DIFFERS'
        print(f"{topic}: {ca} / {cb} messages, {verdict} ({ha[:12]} / {hb[:12]})")
    print('identical' if same else 'bags differ')
    return 0 if same else 1


if __name__ == '__main__':
    sys.exit(main())
