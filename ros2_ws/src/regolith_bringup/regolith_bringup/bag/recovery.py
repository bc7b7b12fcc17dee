"""What a damaged bag lost, and getting the rest back (`ros2 bag info --verify`, `ros2 bag reindex`).

BagReader(recover=True) skips a damaged record and goes on at the next intact chunk (CRC checked).
This module says what the skipped bytes held: the chunks the summary's chunk index places there, with
their per-topic counts from their message index records (both read with the mcap library), and the
bag's totals per topic (the summary's Statistics, else a metadata.yaml written when it was closed)
against what was read. Where neither index nor totals survive, it says that the amount is unknown.
"""

from __future__ import annotations

import io
import os
from dataclasses import dataclass, field
from typing import Dict, List, Optional

from .reader import BagReader, DamagedRange, chunk_indexes, read_summary


@dataclass
class LostChunk:
    offset: int
    log_start: int  # ns
    log_end: int
    counts: Optional[Dict[str, int]]  # per topic; None when its message index is damaged too


@dataclass
class Verification:
    """A full read of a bag with recovery: what was read, what was skipped and what it held."""
    recovered: Dict[str, int]                          # messages read, per topic
    damage: List[DamagedRange]
    lost_chunks: Dict[int, List[LostChunk]] = field(default_factory=dict)  # by index in damage
    expected: Optional[Dict[str, int]] = None          # the bag's own totals per topic, if known
    unattributed: int = 0                              # read, on channels no intact record names
    problem: Optional[str] = None                      # the reader's other findings (truncation...)
    summaries_intact: bool = True
    scan: object = None                                # the reader's ScanResult
    files: List[str] = field(default_factory=list)

    @property
    def damaged(self) -> bool:
        return bool(self.damage or self.unattributed or self.problem or not self.summaries_intact)

    @property
    def lost(self) -> Optional[Dict[str, int]]:
        """Per topic, the bag's totals minus what was read (None when no totals survive)."""
        if self.expected is None:
            return None
        return {t: n - self.recovered.get(t, 0) for t, n in self.expected.items() if n > self.recovered.get(t, 0)}

    def lines(self) -> List[str]:
        out = []
        for i, r in enumerate(self.damage):
            where = f'bytes {r.start}-{r.end}' if not r.final else f'bytes {r.start} to the end of its data'
            out.append(f'damaged: {os.path.basename(r.path)} {where} skipped ({r.reason})')
            for c in self.lost_chunks.get(i, []):
                held = (', '.join(f'{t} {n}' for t, n in sorted(c.counts.items())) if c.counts is not None
                        else 'its message index is damaged too')
                out.append(f'  it held the chunk at byte {c.offset}, log times {c.log_start * 1e-9:.9f}-'
                           f'{c.log_end * 1e-9:.9f} s: {held}')
            if i not in self.lost_chunks:
                out.append('  no intact chunk index describes these bytes'
                           + ('' if self.expected is not None else ': what they held is unknown'))
        if self.unattributed:
            out.append(f'damaged: {self.unattributed} message(s) on channels that no intact record describes '
                       '(dropped)')
        if self.problem and not self.damage:
            out.append(f'damaged: {self.problem}')
        if not self.summaries_intact:
            out.append('damaged: an MCAP summary is missing or fails its CRC check')
        read = sum(self.recovered.values())
        lost = self.lost
        if lost is None:
            out.append(f'read {read} message(s); the bag keeps no intact totals to compare with')
        elif lost:
            total = sum(lost.values())
            out.append(f'read {read} of {read + total} message(s); lost {total}: '
                       + ', '.join(f'{t} {n}' for t, n in sorted(lost.items())))
        else:
            out.append(f'read all {read} message(s)')
        return out


def verify(path: str, claimed: Optional[Dict[str, int]] = None) -> Verification:
    """Read the whole bag with recovery. `claimed`: totals per topic from a metadata.yaml that
    reindex has set aside (otherwise the bag's own metadata.yaml is used, when it has one)."""
    reader = BagReader(path, recover=True, warn=False)
    if claimed is None and reader.has_metadata_file:
        claimed = {t['topic_metadata']['name']: int(t['message_count'])
                   for t in reader.metadata.get('topics_with_message_count', [])}
    scan = reader.scan()
    recovered = {t.name: t.message_count for t in scan.topics}
    summaries = {f: read_summary(f) for f in reader.files}
    result = Verification(recovered=recovered, damage=list(reader.damage), unattributed=reader.unattributed,
                          problem=None if reader.damage else reader.problem,
                          summaries_intact=all(s is not None for s in summaries.values()),
                          scan=scan, files=list(reader.files))
    stats = [s for s in summaries.values() if s is not None and s.statistics is not None]
    if len(stats) == len(reader.files):
        expected: Dict[str, int] = {}
        for s in stats:
            for cid, n in s.statistics.channel_message_counts.items():
                topic = s.channels[cid].topic if cid in s.channels else f'channel {cid}'
                expected[topic] = expected.get(topic, 0) + n
        result.expected = expected
    elif claimed is not None:
        result.expected = dict(claimed)
    for i, r in enumerate(result.damage):
        chunks = [c for c in chunk_indexes(r.path)
                  if c.chunk_start_offset < r.end and c.chunk_start_offset + c.chunk_length > r.start]
        if chunks:
            channels = summaries[r.path].channels
            result.lost_chunks[i] = [LostChunk(c.chunk_start_offset, c.message_start_time, c.message_end_time,
                                               _indexed_counts(r.path, c, channels)) for c in chunks]
    return result


def _indexed_counts(path: str, chunk, channels) -> Optional[Dict[str, int]]:
    """Messages per topic in a chunk, from its message index records (mcap's StreamReader)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import MessageIndex
    from mcap.stream_reader import StreamReader
    if not chunk.message_index_offsets:
        return {}
    start = min(chunk.message_index_offsets.values())
    with open(path, 'rb') as f:
        f.seek(start)
        data = f.read(chunk.message_index_length)
    counts: Dict[str, int] = {}
    try:
        for record in StreamReader(io.BytesIO(data), skip_magic=True).records:
            if isinstance(record, MessageIndex):
                topic = channels[record.channel_id].topic
                counts[topic] = counts.get(topic, 0) + len(record.records)
    except EndOfFile:
        pass  # the slice holds the index records only: no footer after them
    except Exception:  # noqa: BLE001 - a damaged index: the counts are unknown
        return None
    if set(counts) != {channels[c].topic for c in chunk.message_index_offsets if c in channels}:
        return None
    return counts
