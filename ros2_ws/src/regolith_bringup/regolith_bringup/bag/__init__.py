"""rosbag2-compatible MCAP bags without rosbag2 (which is not on PyPI).

BagWriter writes a Jazzy bag directory (``metadata.yaml`` version 9 + ``<name>_0.mcap``) that
real ``ros2 bag``, Foxglove, the ``rosbags`` library and ``mcap_ros2`` read; BagReader reads bag
directories or bare .mcap files, recovers unfinished recordings and reports damage clearly.
Importing this package does not import ROS (rclpy is only needed by the recorder / player nodes
and qos.profile_to_rclpy / profile_from_rclpy).
"""

from typing import List, NamedTuple

from .errors import BagCorruptError, BagError
from .metadata import TopicInfo, format_bag_info, write_metadata_file
from .reader import BagMessage, BagReader, ScanResult
from .schema import message_definition, normalize_type_name, type_hash
from .writer import BagWriter

__all__ = [
    'BagCorruptError', 'BagError', 'BagMessage', 'BagReader', 'BagWriter', 'ScanResult',
    'TopicInfo', 'format_bag_info', 'message_definition', 'normalize_type_name', 'type_hash',
    'write_metadata_file', 'reindex', 'Reindexed',
]


class Reindexed(NamedTuple):
    metadata: dict          # what metadata.yaml now says
    verification: object    # recovery.Verification: what was read, skipped and lost
    kept: List[str]         # damaged originals, kept beside their repaired files


def reindex(path: str) -> Reindexed:
    """Rebuild a bag directory's metadata.yaml from its .mcap files (what `ros2 bag reindex`
    does). Damage is tolerated: the metadata covers what is readable.

    Beyond rosbag2: a damaged file is read with recovery (a damaged chunk is skipped, every intact
    chunk after it read) and rewritten with what was recovered, so that the bag plays; the
    original is kept as <file>.damaged. A file without an MCAP summary (a recorder killed mid-run,
    a truncated copy) is rewritten too, with a proper summary, so that readers that insist on a
    complete file (rosbags, Foxglove, mcap) open it. The result's verification says what was lost,
    against the bag's own totals (its MCAP summaries, or the metadata.yaml it had).
    """
    import os

    from . import metadata as md
    from .reader import read_summary
    from .recovery import verify
    from .writer import finalize_mcap
    if not os.path.isdir(path):
        raise BagError(f"'{path}' is not a bag directory")
    meta_path = os.path.join(path, md.METADATA_FILENAME)
    had = os.path.exists(meta_path)
    claimed = None
    if had:
        try:
            claimed = {t.name: t.message_count for t in md.topics_from_metadata(md.read_metadata_file(path))}
        except (ValueError, KeyError, TypeError):
            claimed = None  # a damaged metadata.yaml claims nothing
        os.replace(meta_path, meta_path + '.bak')  # read the files as they are, not as claimed
    try:
        check = verify(path, claimed)
        scan = check.scan
        meta = md.build_metadata(scan.topics, scan.per_file,
                                 distro=scan.distro or os.environ.get('ROS_DISTRO', ''))
        damaged = {r.path for r in check.damage} | ({f for f in check.files} if check.unattributed else set())
        kept = []
        for f in check.files:
            if f in damaged:
                finalize_mcap(f, meta, keep=f + '.damaged')
                kept.append(f + '.damaged')
            elif read_summary(f) is None:
                finalize_mcap(f, meta)
        md.write_metadata_file(path, meta)
    except BaseException:
        if had and not os.path.exists(meta_path):
            os.replace(meta_path + '.bak', meta_path)
        raise
    if had:
        os.unlink(meta_path + '.bak')
    return Reindexed(meta, check, kept)
