"""`ros2 bag record | play | info | reindex` (Jazzy ros2bag behaviour, MCAP storage only).

rosbag2 (C++ and rosbag2_py) is not on PyPI, so the bag format and the recorder / player live in
the workspace package regolith_bringup (regolith_bringup.bag: ROS-free MCAP writer / reader;
regolith_bringup.nodes.recorder / .player: the rclpy nodes). They are imported lazily, only when
a bag verb runs: that package must also work where this CLI is absent (a native ROS install runs
the recorder with the real `ros2 run`), so it cannot depend on ros2_pip_cli, and this CLI stays
importable (and its other commands usable) when the workspace is not sourced.
"""

from __future__ import annotations

import os
import sys

from . import Verb, add_verbs, dispatch

DESCRIPTION = 'Various rosbag related sub-commands'
_NOT_SOURCED = ("'ros2 bag' needs the regolith_bringup package of this workspace, which is not "
                'importable ({error}); source env.sh (or ros2_ws/install/setup.bash) first')


def _import(module: str):
    import importlib
    try:
        return importlib.import_module(module)
    except ImportError as e:
        if module.startswith('regolith_bringup') and (e.name or '').startswith('regolith_bringup'):
            raise RuntimeError(_NOT_SOURCED.format(error=e)) from None
        raise


def _ros_args():
    """Arguments after --ros-args on the command line (passed to the node)."""
    argv = sys.argv
    if '--ros-args' not in argv:
        return []
    rest = argv[argv.index('--ros-args') + 1:]
    return rest[:rest.index('--')] if '--' in rest else rest


# --- record -----------------------------------------------------------------------------------

def _add_or_defer(parser, module: str, adder: str) -> None:
    """Add the verb's options from regolith_bringup; if it is not importable, accept anything
    so that `ros2 bag <verb>` reports why instead of an argparse error."""
    import argparse
    try:
        getattr(_import(module), adder)(parser)
    except RuntimeError as e:
        parser.add_argument('_unavailable_args', nargs=argparse.REMAINDER, help=argparse.SUPPRESS)
        parser.set_defaults(_unavailable=str(e))


def _record_args(parser):
    _add_or_defer(parser, 'regolith_bringup.nodes.parameters', 'add_record_arguments')  # without rclpy


def _record(args):
    if getattr(args, '_unavailable', None):
        return args._unavailable
    recorder = _import('regolith_bringup.nodes.recorder')
    if not (args.all or args.all_topics or args.topics or args.regex):
        return 'Need to specify one option out of --all, --all-topics, --regex and topics'
    import argparse
    defaults = argparse.ArgumentParser()
    recorder.add_record_arguments(defaults)
    return recorder.run(args, _ros_args(), defaults=defaults.parse_args([]))


# --- play -------------------------------------------------------------------------------------

def _play_args(parser):
    _add_or_defer(parser, 'regolith_bringup.nodes.player', 'add_play_arguments')


def _play(args):
    if getattr(args, '_unavailable', None):
        return args._unavailable
    if not os.path.exists(args.bag_path):
        return f"[ERROR] [ros2bag]: bag path '{args.bag_path}' does not exist"
    player = _import('regolith_bringup.nodes.player')
    return player.run(args, _ros_args())


# --- info -------------------------------------------------------------------------------------

def _info_args(parser):
    parser.add_argument('bag_path', help='Bag to open')
    parser.add_argument('-s', '--storage', default='mcap', choices=['mcap'],
                        help="Storage implementation of bag. Only 'mcap' here.")
    parser.add_argument('-t', '--topic-name', action='store_true',
                        help='Only display topic names.')
    parser.add_argument('-v', '--verbose', action='store_true',
                        help='Display the size contribution of each topic (scans the bag)')
    parser.add_argument('--verify', action='store_true',
                        help='(regolith) Read every record and check every CRC; say what is damaged '
                             'and what it held; exit code 1 if anything is')


def _info(args):
    bag = _import('regolith_bringup.bag')
    md = _import('regolith_bringup.bag.metadata')
    if not os.path.exists(args.bag_path):
        return f"[ERROR] [ros2bag]: bag path '{args.bag_path}' does not exist"
    try:
        reader = bag.BagReader(args.bag_path, strict=False, warn=False)
        metadata = reader.metadata
        scan = None
        if not reader.has_metadata_file or args.verbose:
            scan = reader.scan()
        elif not _mcap_files_complete(reader):
            # metadata.yaml promises a closed bag: check the data is all there.
            scan = reader.scan()
        if scan is not None and scan.problem:
            print(f'[WARN] [ros2bag]: {scan.problem}', file=sys.stderr)
    except bag.BagError as e:
        return f'[ERROR] [ros2bag]: {e}'
    if args.verify:
        return _verify(args.bag_path)
    if args.topic_name:
        for topic in md.topics_from_metadata(metadata):
            if not md.is_service_event_topic(topic.name, topic.type):
                print(topic.name)
        return 0
    print(md.format_bag_info(metadata, reader.bag_size, verbose=args.verbose,
                             topic_sizes=scan.sizes if scan is not None else None))
    return 0


def _verify(path):
    recovery = _import('regolith_bringup.bag.recovery')
    check = recovery.verify(path)
    lines = check.lines()
    if check.damaged:
        for line in lines[:-1]:
            print(f'[WARN] [ros2bag]: {line}', file=sys.stderr)
        print(f"[ERROR] [ros2bag]: {path} is damaged: {lines[-1]}; `ros2 bag reindex` recovers every "
              'intact chunk', file=sys.stderr)
        return 1
    print(f'Verified {path}: every chunk and summary passes its CRC check; {lines[-1]}')
    return 0


def _mcap_files_complete(reader) -> bool:
    from regolith_bringup.bag.reader import read_summary
    return all(read_summary(f) is not None for f in reader.files)


# --- reindex ----------------------------------------------------------------------------------

def _reindex_args(parser):
    parser.add_argument('bag_path', help='Bag to reindex')
    parser.add_argument('-s', '--storage', default='mcap', choices=['mcap'],
                        help="Storage implementation of bag. Only 'mcap' here.")


def _reindex(args):
    bag = _import('regolith_bringup.bag')
    try:
        result = bag.reindex(args.bag_path)
    except bag.BagError as e:
        return f'[ERROR] [ros2bag]: {e}'
    meta, check = result.metadata, result.verification
    for line in check.lines()[:-1]:
        print(f'[WARN] [ros2bag]: {line}', file=sys.stderr)
    for kept in result.kept:
        print(f'[WARN] [ros2bag]: rewrote {kept[:-len(".damaged")]} with what was recovered; the damaged '
              f'original is {kept}', file=sys.stderr)
    print(f"Reindexed {args.bag_path}: {meta['message_count']} message(s) on "
          f"{len(meta['topics_with_message_count'])} topic(s)" + (f"; {check.lines()[-1]}" if check.damaged else ''))
    return 0


VERBS = [
    Verb('info', 'Print information about a bag to the screen', _info_args, _info),
    Verb('play', 'Play back ROS data from a bag', _play_args, _play),
    Verb('record', 'Record ROS data to a bag', _record_args, _record),
    Verb('reindex', 'Reconstruct metadata file for a bag', _reindex_args, _reindex),
]


def add_arguments(parser, cli_name):
    add_verbs(parser, cli_name, VERBS)


def main(*, parser, args):
    return dispatch(args)
