"""BagReader: reads rosbag2 MCAP bags (a bag directory or a bare .mcap), tolerating damage.

Messages are read by scanning the MCAP data section record by record (not through the summary),
so a file without a summary - a recording that was killed, or a truncated copy - still gives
every message up to the damage. What happens at the damage:

* Structural damage (a record that does not parse, a chunk failing its CRC or decompression, an
  impossible record length) is always an error: in strict mode (the default) iteration yields
  every message before the damaged record and then raises BagCorruptError.
* A file that simply ends early (no footer): if the bag claims more messages than were read
  (its metadata.yaml, written when a recording is closed, lists more), it was truncated: the
  same BagCorruptError. If nothing claims more (no metadata.yaml: the recorder was killed before
  closing, or a bare .mcap), it is an unfinished recording: everything readable is returned, a
  warning is logged and `problem` says what was recovered. ``ros2 bag reindex`` then writes its
  metadata.yaml (and rewrites the file with a proper summary, for readers that need one).

Inside an uncompressed chunk cut by truncation, the complete messages before the cut are still
returned; a chunk with a bad CRC is dropped whole (a CRC cannot tell where in it the damage is).
With strict=False nothing is raised: the damage is logged and recorded in `problem`.
With recover=True (what `ros2 bag reindex` and `ros2 bag info --verify` use) a damaged record does
not end the read either: it is listed in `damage` and reading goes on at the next intact chunk, so
that every intact chunk after the damage is read too (regolith_bringup.bag.recovery says what the
skipped bytes held).
"""

from __future__ import annotations

import glob
import heapq
import logging
import mmap
import os
import struct
import zlib
from dataclasses import dataclass, field
from typing import Dict, Iterable, Iterator, List, NamedTuple, Optional, Tuple

from . import metadata as md
from . import qos as qos_mod
from .compression import decompress
from .errors import BagCorruptError, BagError

LOG = logging.getLogger('regolith_bringup.bag')

MAGIC = b'\x89MCAP0\r\n'
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = \
    0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_ATTACHMENT_INDEX = 0x07, 0x08, 0x09, 0x0A
OP_STATISTICS, OP_METADATA, OP_METADATA_INDEX, OP_SUMMARY_OFFSET, OP_DATA_END = \
    0x0B, 0x0C, 0x0D, 0x0E, 0x0F
OPCODE_NAMES = {
    OP_HEADER: 'Header', OP_FOOTER: 'Footer', OP_SCHEMA: 'Schema', OP_CHANNEL: 'Channel',
    OP_MESSAGE: 'Message', OP_CHUNK: 'Chunk', OP_MESSAGE_INDEX: 'MessageIndex',
    OP_CHUNK_INDEX: 'ChunkIndex', OP_ATTACHMENT: 'Attachment',
    OP_ATTACHMENT_INDEX: 'AttachmentIndex', OP_STATISTICS: 'Statistics', OP_METADATA: 'Metadata',
    OP_METADATA_INDEX: 'MetadataIndex', OP_SUMMARY_OFFSET: 'SummaryOffset',
    OP_DATA_END: 'DataEnd'}
FOOTER_SIZE = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc
RECORD_HEADER = 9
_MSG_HEADER = struct.Struct('<HIQQ')  # channel_id, sequence, log_time, publish_time
_CHUNK_HEADER = struct.Struct('<QQQI')  # start, end, uncompressed_size, uncompressed_crc
_U16, _U32, _U64 = struct.Struct('<H'), struct.Struct('<I'), struct.Struct('<Q')
# A single record larger than this is taken as a damaged length field, not a real record.
MAX_RECORD_LENGTH = 1 << 36
RECOVERY_HINT = ('the recording was not closed properly or the file was truncated; '
                 '`ros2 bag reindex <bag>` writes metadata.yaml for what can be read')


class BagMessage(NamedTuple):
    """One message: topic, type ('pkg/msg/T'), CDR bytes, log_time (receive, ns),
    publish_time (send, ns)."""
    topic: str
    type: str
    data: bytes
    log_time: int
    publish_time: int


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: Dict[str, str]


class _Malformed(Exception):
    pass


class _Damage(Exception):
    """Internal: where and how a file is damaged. kind: 'corrupt', 'truncated' or 'no_footer'."""

    def __init__(self, kind: str, offset: int, reason: str):
        super().__init__(reason)
        self.kind, self.offset, self.reason = kind, offset, reason


@dataclass
class DamagedRange:
    """Bytes [start, end) of a file that recovery skipped (end = the next intact chunk, or the
    file's size when none came after: final), and why."""
    path: str
    start: int
    end: int
    reason: str
    final: bool = False


# --- low-level parsing -----------------------------------------------------------------------

def _u16(buf, pos, end):
    if pos + 2 > end:
        raise _Malformed('field runs past the end of its record')
    return _U16.unpack_from(buf, pos)[0], pos + 2


def _u32(buf, pos, end):
    if pos + 4 > end:
        raise _Malformed('field runs past the end of its record')
    return _U32.unpack_from(buf, pos)[0], pos + 4


def _u64(buf, pos, end):
    if pos + 8 > end:
        raise _Malformed('field runs past the end of its record')
    return _U64.unpack_from(buf, pos)[0], pos + 8


def _bytes(buf, pos, end, length):
    if length < 0 or pos + length > end:
        raise _Malformed(f'a {length}-byte field runs past the end of its record')
    return bytes(buf[pos:pos + length]), pos + length


def _string(buf, pos, end):
    length, pos = _u32(buf, pos, end)
    raw, pos = _bytes(buf, pos, end, length)
    try:
        return raw.decode('utf-8'), pos
    except UnicodeDecodeError:
        raise _Malformed('a string field is not valid UTF-8') from None


def _string_map(buf, pos, end):
    length, pos = _u32(buf, pos, end)
    stop = pos + length
    if stop > end:
        raise _Malformed('a map field runs past the end of its record')
    out = {}
    while pos < stop:
        key, pos = _string(buf, pos, stop)
        value, pos = _string(buf, pos, stop)
        out[key] = value
    return out, pos


def _parse_schema(buf, pos, end) -> Schema:
    sid, pos = _u16(buf, pos, end)
    name, pos = _string(buf, pos, end)
    encoding, pos = _string(buf, pos, end)
    length, pos = _u32(buf, pos, end)
    data, pos = _bytes(buf, pos, end, length)
    return Schema(sid, name, encoding, data)


def _parse_channel(buf, pos, end) -> Channel:
    cid, pos = _u16(buf, pos, end)
    schema_id, pos = _u16(buf, pos, end)
    topic, pos = _string(buf, pos, end)
    encoding, pos = _string(buf, pos, end)
    meta, pos = _string_map(buf, pos, end)
    return Channel(cid, schema_id, topic, encoding, meta)


def _parse_metadata(buf, pos, end) -> Tuple[str, Dict[str, str]]:
    name, pos = _string(buf, pos, end)
    meta, pos = _string_map(buf, pos, end)
    return name, meta


def _check_message_index(buf, pos, end) -> None:
    # Not needed to read messages, but a damaged one means the bytes around it are suspect.
    _cid, pos = _u16(buf, pos, end)
    length, pos = _u32(buf, pos, end)
    if pos + length != end or length % 16:
        raise _Malformed('inconsistent lengths')


@dataclass
class _Statistics:
    message_count: int
    message_start_time: int
    message_end_time: int
    channel_message_counts: Dict[int, int]


def _parse_statistics(buf, pos, end) -> _Statistics:
    message_count, pos = _u64(buf, pos, end)
    pos += 2 + 4 + 4 + 4 + 4  # schema, channel, attachment, metadata, chunk counts
    start, pos = _u64(buf, pos, end)
    stop, pos = _u64(buf, pos, end)
    length, pos = _u32(buf, pos, end)
    counts = {}
    limit = pos + length
    if limit > end:
        raise _Malformed('statistics map runs past the end of its record')
    while pos < limit:
        cid, pos = _u16(buf, pos, limit)
        count, pos = _u64(buf, pos, limit)
        counts[cid] = count
    return _Statistics(message_count, start, stop, counts)


# --- scanning ---------------------------------------------------------------------------------

class _FileScan:
    """Sequential scan of one .mcap file's data section.

    Yields ('schema', Schema) / ('channel', Channel) / ('message', channel_id, log_time,
    publish_time, start, end, buf) / ('metadata', name, map) items; message data is buf[start:end].
    Raises _Damage at the first damage, or when the file ends without DataEnd / footer.
    """

    def __init__(self, path: str):
        self.path = path
        self.offset = 0
        self._known: Optional[List[int]] = None

    def items(self, mm, size: int, damage: Optional[List['DamagedRange']] = None,
              chunk_offsets: Iterable[int] = ()) -> Iterator[tuple]:
        """The items (class doc). With a `damage` list (recovery), a damaged record does not end
        the scan: it is noted there and the scan goes on at the next intact chunk (its CRC checked),
        found through `chunk_offsets` (the summary's chunk index) or by searching the bytes."""
        if size < len(MAGIC) and MAGIC.startswith(bytes(mm[:size])):
            raise _Damage('truncated', 0, 'the file ends inside the MCAP magic bytes')
        if mm[:len(MAGIC)] != MAGIC:
            raise _Damage('corrupt', 0, 'not an MCAP file (bad magic bytes)')
        off = len(MAGIC)
        first = True
        known = sorted(chunk_offsets)
        self._known = known if damage is not None else None  # recovering: see _record
        while True:
            self.offset = off
            if off == size:
                raise _Damage('no_footer', off, 'the file ends without the MCAP summary and '
                                                'footer')
            try:
                for item in self._record(mm, off, size, first):
                    if item[0] == 'end':
                        off = item[1]
                        break
                    yield item
                else:
                    return  # DataEnd or Footer: the summary section follows, the data is complete
            except _Damage as d:
                if damage is None or d.kind == 'no_footer':
                    raise
                resume = self._resync(mm, size, off, known)
                if resume is None:
                    if d.kind == 'truncated':
                        raise  # a file cut short: the reader's truncation policy applies
                    damage.append(DamagedRange(self.path, d.offset, size, d.reason, final=True))
                    return  # nothing intact after it
                damage.append(DamagedRange(self.path, d.offset, resume, d.reason))
                off = resume
            first = False

    def _record(self, mm, off: int, size: int, first: bool) -> Iterator[tuple]:
        """The items of the record at off, then ('end', next offset); returns without 'end' at
        DataEnd / Footer. Raises _Damage."""
        if off + RECORD_HEADER > size:
            raise _Damage('truncated', off, 'the file ends inside a record header')
        opcode = mm[off]
        length = _U64.unpack_from(mm, off + 1)[0]
        name = OPCODE_NAMES.get(opcode)
        if name is None and opcode < 0x80:  # 0x80-0xff are private records: skippable
            raise _Damage('corrupt', off, f'invalid record opcode 0x{opcode:02x}')
        if length > MAX_RECORD_LENGTH:
            raise _Damage('corrupt', off, f'{name or "record"} with an impossible length '
                                          f'({length} bytes)')
        body, end = off + RECORD_HEADER, off + RECORD_HEADER + length
        if first and opcode != OP_HEADER:
            raise _Damage('corrupt', off, 'the first record is not an MCAP Header')
        if end > size:
            if self._known is not None and self._resync(mm, size, off, self._known) is not None:
                # intact chunks follow: not a cut but a damaged length, and nothing in this
                # record can be trusted
                raise _Damage('corrupt', off, f'{name or "record"} length runs past the end of '
                                              'the file')
            if opcode == OP_CHUNK:
                # Cut inside a chunk: an uncompressed one still holds whole messages.
                try:
                    yield from self._partial_chunk(mm, body, size)
                except _Malformed:
                    pass  # garbage before the cut: what parsed so far stands
            raise _Damage('truncated', off, f'the file ends inside a {name or "record"} '
                                            f'record ({max(0, size - body)} of {length} '
                                            'bytes present)')
        try:
            if opcode == OP_CHUNK:
                yield from self._chunk(mm, body, end)
            elif opcode == OP_MESSAGE:
                yield self._message(mm, body, end)
            elif opcode == OP_SCHEMA:
                yield ('schema', _parse_schema(mm, body, end))
            elif opcode == OP_CHANNEL:
                yield ('channel', _parse_channel(mm, body, end))
            elif opcode == OP_METADATA:
                yield ('metadata',) + _parse_metadata(mm, body, end)
            elif opcode == OP_MESSAGE_INDEX:
                _check_message_index(mm, body, end)
            elif opcode == OP_HEADER:
                _string(mm, body, end)  # profile
            elif opcode in (OP_DATA_END, OP_FOOTER):
                return
        except _Malformed as e:
            raise _Damage('corrupt', off, f'malformed {name} record: {e}') from None
        yield ('end', end)

    def _resync(self, mm, size: int, damaged: int, known: List[int]) -> Optional[int]:
        """The offset of the first intact chunk after the damaged record at `damaged`: a chunk
        index offset when one checks out, else the first 0x06 byte that starts a chunk whose
        lengths agree and whose CRC matches (a chance match of a CRC-32 is ~1 in 4e9)."""
        for offset in known:
            if offset > damaged and self._intact_chunk_at(mm, offset, size):
                return offset
        pos = damaged + 1
        while True:
            pos = mm.find(b'\x06', pos, size)
            if pos < 0:
                return None
            if self._intact_chunk_at(mm, pos, size):
                return pos
            pos += 1

    def _intact_chunk_at(self, mm, off: int, size: int) -> bool:
        if off + RECORD_HEADER + _CHUNK_HEADER.size + 12 > size or mm[off] != OP_CHUNK:
            return False
        length = _U64.unpack_from(mm, off + 1)[0]
        body, end = off + RECORD_HEADER, off + RECORD_HEADER + length
        if end > size:
            return False
        try:
            usize, crc, compression, records_len, pos = self._chunk_header(mm, body, end)
            if pos + records_len != end or compression not in ('', 'lz4', 'zstd') or crc == 0:
                return False  # without a CRC a chance match could not be told from a chunk
            for _ in self._chunk(mm, body, end):
                pass
        except _Malformed:
            return False
        return True

    @staticmethod
    def _message(buf, pos, end):
        if pos + _MSG_HEADER.size > end:
            raise _Malformed('message record too short')
        cid, _seq, log_time, publish_time = _MSG_HEADER.unpack_from(buf, pos)
        return ('message', cid, log_time, publish_time, pos + _MSG_HEADER.size, end, buf)

    def _chunk_header(self, buf, pos, end):
        if pos + _CHUNK_HEADER.size > end:
            raise _Malformed('chunk header too short')
        start, stop, usize, crc = _CHUNK_HEADER.unpack_from(buf, pos)
        pos += _CHUNK_HEADER.size
        compression, pos = _string(buf, pos, end)
        records_len, pos = _u64(buf, pos, end)
        return usize, crc, compression, records_len, pos

    def _chunk(self, mm, body, end):
        usize, crc, compression, records_len, pos = self._chunk_header(mm, body, end)
        if pos + records_len > end:
            raise _Malformed('chunk records run past the end of the chunk')
        raw = mm[pos:pos + records_len]
        try:
            data = decompress(compression, raw, usize)
        except ValueError as e:
            raise _Malformed(str(e)) from None
        if len(data) != usize:
            raise _Malformed(f'chunk decompresses to {len(data)} bytes, header says {usize}')
        if crc and zlib.crc32(data) != crc:
            raise _Malformed('chunk fails its CRC check')
        yield from self._chunk_records(data, 0, len(data), strict=True)

    def _partial_chunk(self, mm, body, size):
        try:
            usize, crc, compression, records_len, pos = self._chunk_header(mm, body, size)
        except _Malformed:
            return
        if compression != '':
            return
        yield from self._chunk_records(mm, pos, min(size, pos + records_len), strict=False)

    def _chunk_records(self, buf, pos, end, strict: bool):
        while pos < end:
            if pos + RECORD_HEADER > end:
                if strict:
                    raise _Malformed('a record header runs past the end of the chunk')
                return
            opcode = buf[pos]
            length = _U64.unpack_from(buf, pos + 1)[0]
            body, rec_end = pos + RECORD_HEADER, pos + RECORD_HEADER + length
            if rec_end > end:
                if strict:
                    raise _Malformed(f'a {OPCODE_NAMES.get(opcode, "record")} inside the chunk '
                                     'runs past its end')
                return
            if opcode == OP_MESSAGE:
                yield self._message(buf, body, rec_end)
            elif opcode == OP_SCHEMA:
                yield ('schema', _parse_schema(buf, body, rec_end))
            elif opcode == OP_CHANNEL:
                yield ('channel', _parse_channel(buf, body, rec_end))
            elif opcode not in OPCODE_NAMES and opcode < 0x80:
                raise _Malformed(f'invalid record opcode 0x{opcode:02x} inside the chunk')
            pos = rec_end


@dataclass
class _Summary:
    schemas: Dict[int, Schema]
    channels: Dict[int, Channel]
    statistics: Optional[_Statistics]
    metadata: Dict[str, Dict[str, str]]


def read_summary(path: str) -> Optional[_Summary]:
    """The summary section of a closed .mcap (None if absent, incomplete or failing its CRC)."""
    try:
        with open(path, 'rb') as f:
            size = os.fstat(f.fileno()).st_size
            if size < len(MAGIC) * 2 + FOOTER_SIZE:
                return None
            with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as mm:
                return _read_summary(mm, size)
    except (OSError, ValueError, _Malformed):
        return None


def chunk_indexes(path: str) -> list:
    """The summary's chunk indexes (mcap.records.ChunkIndex: offsets, lengths, log times, message
    index offsets), read by the mcap library; [] if there is no intact summary."""
    import mcap.reader
    if read_summary(path) is None:  # the library does not check the summary's CRC: ours does
        return []
    try:
        with open(path, 'rb') as f:
            summary = mcap.reader.make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - any failure means: no usable index
        return []
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset) if summary else []


def _read_summary(mm, size) -> Optional[_Summary]:
    if mm[size - len(MAGIC):size] != MAGIC or mm[:len(MAGIC)] != MAGIC:
        return None
    foot = size - len(MAGIC) - FOOTER_SIZE
    if mm[foot] != OP_FOOTER or _U64.unpack_from(mm, foot + 1)[0] != 20:
        return None
    summary_start, summary_offset_start, crc = struct.unpack_from('<QQI', mm, foot + 9)
    if summary_start == 0:
        return None
    if summary_start < len(MAGIC) or summary_start > foot:
        raise _Malformed('bad summary offset')
    if crc and zlib.crc32(mm[summary_start:foot + 9 + 16]) != crc:
        raise _Malformed('summary CRC mismatch')
    out = _Summary({}, {}, None, {})
    pos = summary_start
    metadata_offsets = []
    while pos < foot:
        opcode = mm[pos]
        length = _U64.unpack_from(mm, pos + 1)[0]
        body, end = pos + RECORD_HEADER, pos + RECORD_HEADER + length
        if end > foot:
            raise _Malformed('summary record runs into the footer')
        if opcode == OP_SCHEMA:
            s = _parse_schema(mm, body, end)
            out.schemas[s.id] = s
        elif opcode == OP_CHANNEL:
            c = _parse_channel(mm, body, end)
            out.channels[c.id] = c
        elif opcode == OP_STATISTICS:
            out.statistics = _parse_statistics(mm, body, end)
        elif opcode == OP_METADATA_INDEX:
            offset, p = _u64(mm, body, end)
            _length, p = _u64(mm, p, end)
            name, p = _string(mm, p, end)
            metadata_offsets.append((name, offset))
        pos = end
    for name, offset in metadata_offsets:
        if offset + RECORD_HEADER <= size and mm[offset] == OP_METADATA:
            length = _U64.unpack_from(mm, offset + 1)[0]
            rec_name, meta = _parse_metadata(mm, offset + RECORD_HEADER,
                                             offset + RECORD_HEADER + length)
            out.metadata[rec_name] = meta
    return out


# --- the reader -------------------------------------------------------------------------------

@dataclass
class ScanResult:
    """What a full scan of a bag found."""
    topics: List[md.TopicInfo]
    sizes: Dict[str, int]          # serialized bytes per topic
    message_count: int
    start_time: int                # ns, 0 if no message
    end_time: int
    problem: Optional[str] = None  # None when every file was complete
    complete: bool = True          # False if data was missing or damaged
    distro: str = ''
    per_file: List[md.FileInfo] = field(default_factory=list)


class BagReader:
    """Reads a bag directory (metadata.yaml + .mcap files) or a bare .mcap file.

    Iterate it (or call messages()) for BagMessage tuples in file order; messages(order=
    'log_time') sorts them by receive time. `topics`, `metadata`, `message_count`,
    `start_time`, `end_time` describe the bag: from metadata.yaml when the bag was closed
    properly, otherwise from the MCAP summary, otherwise from a scan of what is readable.
    """

    def __init__(self, path: str, *, strict: bool = True, warn: bool = True, recover: bool = False):
        self.path = os.path.abspath(path)
        self.strict = strict and not recover
        self.warn = warn  # log recoveries / damage (with strict=False) as warnings
        # recover: skip a damaged record and go on at the next intact chunk (damage lists what
        # was skipped); messages on channels that no intact record describes are counted
        self.recover = recover
        self.damage: List[DamagedRange] = []
        self.unattributed = 0
        self.problem: Optional[str] = None
        self._metadata_file: Optional[dict] = None
        self._metadata: Optional[dict] = None
        self._topics: Optional[Dict[str, md.TopicInfo]] = None
        self._scan: Optional[ScanResult] = None
        if os.path.isdir(self.path):
            self.directory = self.path
            meta_path = os.path.join(self.path, md.METADATA_FILENAME)
            if os.path.isfile(meta_path):
                try:
                    self._metadata_file = md.read_metadata_file(self.path)
                except ValueError as e:
                    raise BagError(str(e)) from None
                storage = self._metadata_file.get('storage_identifier')
                if storage != md.STORAGE_ID:
                    raise BagError(f"{self.path}: storage '{storage}' is not supported "
                                   "(only 'mcap')")
                rel = list(self._metadata_file.get('relative_file_paths') or [])
                self.files = [os.path.join(self.path, r) for r in rel]
                missing = [f for f in self.files if not os.path.isfile(f)]
                if missing:
                    raise BagError(f'{self.path}: metadata.yaml lists missing file(s): '
                                   + ', '.join(os.path.basename(m) for m in missing))
            else:
                self.files = sorted(glob.glob(os.path.join(self.path, '*.mcap')))
                if not self.files:
                    raise BagError(f"'{path}' is not a bag: no metadata.yaml and no .mcap file")
        elif os.path.isfile(self.path):
            self.directory = os.path.dirname(self.path)
            self.files = [self.path]
        else:
            raise BagError(f"bag '{path}' does not exist")
        for f in self.files:
            with open(f, 'rb') as fh:
                head = fh.read(len(MAGIC))
            if head != MAGIC:
                if len(head) < len(MAGIC) and MAGIC.startswith(head):
                    continue  # empty / cut before the magic: handled as damage when read
                raise BagError(f"'{f}' is not an MCAP file (bad magic bytes)")

    # --- description ---------------------------------------------------------------------

    @property
    def has_metadata_file(self) -> bool:
        return self._metadata_file is not None

    @property
    def bag_size(self) -> int:
        return sum(os.path.getsize(f) for f in self.files)

    @property
    def metadata(self) -> dict:
        """The bag's metadata mapping (metadata.yaml's, or rebuilt from the MCAP contents)."""
        if self._metadata is None:
            if self._metadata_file is not None:
                self._metadata = self._metadata_file
            else:
                self._metadata = self._reconstruct_metadata()
        return self._metadata

    @property
    def topics(self) -> Dict[str, md.TopicInfo]:
        if self._topics is None:
            self._topics = {t.name: t for t in md.topics_from_metadata(self.metadata)}
        return self._topics

    @property
    def message_count(self) -> int:
        return int(self.metadata['message_count'])

    @property
    def start_time(self) -> int:
        return int(self.metadata['starting_time']['nanoseconds_since_epoch'])

    @property
    def duration(self) -> int:
        return int(self.metadata['duration']['nanoseconds'])

    @property
    def end_time(self) -> int:
        return self.start_time + self.duration

    def _reconstruct_metadata(self) -> dict:
        summaries = [read_summary(f) for f in self.files]
        if all(s is not None and s.statistics is not None for s in summaries):
            topics: Dict[str, md.TopicInfo] = {}
            files = []
            distro = ''
            for path, s in zip(self.files, summaries):
                for cid, ch in sorted(s.channels.items()):
                    info = topics.get(ch.topic)
                    if info is None:
                        info = topics[ch.topic] = _topic_from_channel(ch, s.schemas)
                    info.message_count += s.statistics.channel_message_counts.get(cid, 0)
                st = s.statistics
                files.append(md.FileInfo(
                    path=os.path.relpath(path, self.directory),
                    starting_time_ns=st.message_start_time,
                    duration_ns=st.message_end_time - st.message_start_time,
                    message_count=st.message_count))
                distro = distro or _distro_from_record(s.metadata.get('rosbag2'))
            return md.build_metadata(list(topics.values()), files,
                                     distro=distro or os.environ.get('ROS_DISTRO', ''))
        scan = self.scan()
        return md.build_metadata(scan.topics, scan.per_file,
                                 distro=scan.distro or os.environ.get('ROS_DISTRO', ''))

    # --- messages ------------------------------------------------------------------------

    def __iter__(self) -> Iterator[BagMessage]:
        return self.messages()

    def messages(self, topics: Optional[Iterable[str]] = None, *, order: str = 'file',
                 reorder_window: float = 1.0, max_queue: int = 100_000) -> Iterator[BagMessage]:
        """Messages, optionally only those of `topics`. See the module docstring for what
        happens at damage.

        order='file': as stored (the recorder stores each topic in receive order, but drains
        topics one after the other, so topics interleave only roughly by time).
        order='log_time': by receive time, sorted within a look-ahead of `reorder_window`
        seconds (at most `max_queue` messages); exact unless a message is stored more than
        that late, which the recorder never does by more than its own stalls.
        """
        if order == 'file':
            yield from self._file_order(topics)
            return
        if order != 'log_time':
            raise ValueError(f"order must be 'file' or 'log_time', not {order!r}")
        window = int(reorder_window * 1e9)
        heap: list = []
        newest, seq = None, 0
        try:
            for m in self._file_order(topics):
                heapq.heappush(heap, (m.log_time, seq, m))
                seq += 1
                newest = m.log_time if newest is None else max(newest, m.log_time)
                while heap and (newest - heap[0][0] > window or len(heap) > max_queue):
                    yield heapq.heappop(heap)[2]
        except BagCorruptError:
            while heap:  # everything read before the damage still comes out, then the error
                yield heapq.heappop(heap)[2]
            raise
        while heap:
            yield heapq.heappop(heap)[2]

    def _file_order(self, topics: Optional[Iterable[str]] = None) -> Iterator[BagMessage]:
        wanted = set(topics) if topics is not None else None
        for item in self._items():
            if item[0] == 'message':
                _, topic, type_name, log_time, publish_time, start, end, buf = item
                if wanted is None or topic in wanted:
                    yield BagMessage(topic, type_name, bytes(buf[start:end]), log_time,
                                     publish_time)

    def scan(self) -> ScanResult:
        """Read the whole bag once (not raising on damage): topics with counts and sizes,
        times, and what is wrong if anything."""
        if self._scan is not None:
            return self._scan
        strict, self.strict = self.strict, False
        try:
            topics: Dict[str, md.TopicInfo] = {}
            sizes: Dict[str, int] = {}
            per_file: List[md.FileInfo] = []
            distro = ''
            count, start, end = 0, None, 0
            current = None
            for item in self._items(with_boundaries=True):
                kind = item[0]
                if kind == 'file':
                    current = md.FileInfo(path=os.path.relpath(item[1], self.directory))
                    per_file.append(current)
                    f_start, f_end = None, 0
                elif kind == 'channel':
                    ch, schemas = item[1], item[2]
                    if ch.topic not in topics:
                        topics[ch.topic] = _topic_from_channel(ch, schemas)
                        sizes.setdefault(ch.topic, 0)
                elif kind == 'metadata':
                    if item[1] == 'rosbag2':
                        distro = distro or _distro_from_record(item[2])
                elif kind == 'message':
                    _, topic, _type, log_time, _pub, s, e, _buf = item
                    topics[topic].message_count += 1
                    sizes[topic] += e - s
                    count += 1
                    start = log_time if start is None else min(start, log_time)
                    end = max(end, log_time)
                    f_start = log_time if f_start is None else min(f_start, log_time)
                    f_end = max(f_end, log_time)
                    current.message_count += 1
                    current.starting_time_ns = f_start
                    current.duration_ns = f_end - f_start
            self._scan = ScanResult(
                topics=list(topics.values()), sizes=sizes, message_count=count,
                start_time=start or 0, end_time=end if start is not None else 0,
                problem=self.problem, complete=self.problem is None, distro=distro,
                per_file=per_file)
            return self._scan
        finally:
            self.strict = strict

    def verify(self) -> ScanResult:
        """Full scan; in strict mode raises BagCorruptError if the bag is damaged."""
        self._scan = None
        strict = self.strict
        result = self.scan()
        if strict and self._last_error is not None:
            raise self._last_error
        return result

    _last_error: Optional[BagCorruptError] = None

    def _items(self, with_boundaries: bool = False) -> Iterator[tuple]:
        """Messages (resolved to topic/type) and, with_boundaries, 'file' / 'channel' /
        'metadata' items, across all files; applies the damage policy."""
        total = 0
        self.problem = None
        self._last_error = None
        self.damage, self.unattributed = [], 0
        for path in self.files:
            if with_boundaries:
                yield ('file', path)
            schemas: Dict[int, Schema] = {}
            channels: Dict[int, Tuple[str, str]] = {}
            scan = _FileScan(path)
            damage, offsets = None, ()
            if self.recover:
                # the summary's channels (a chunk holding a channel's record may be the damaged
                # one) and chunk offsets, when the summary is intact (its CRC checked)
                damage, summary = [], read_summary(path)
                if summary is not None:
                    schemas.update(summary.schemas)
                    for ch in summary.channels.values():
                        schema = schemas.get(ch.schema_id)
                        channels[ch.id] = (ch.topic, schema.name if schema else '')
                        if with_boundaries:
                            yield ('channel', ch, schemas)
                    offsets = [c.chunk_start_offset for c in chunk_indexes(path)]
            with open(path, 'rb') as fh:
                size = os.fstat(fh.fileno()).st_size
                mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) if size else b''
                try:
                    try:
                        for item in scan.items(mm, size, damage, offsets):
                            kind = item[0]
                            if kind == 'message':
                                cid = item[1]
                                resolved = channels.get(cid)
                                if resolved is None and self.recover:
                                    self.unattributed += 1
                                    continue
                                if resolved is None:
                                    raise _Damage('corrupt', scan.offset,
                                                  f'message on unknown channel {cid}')
                                total += 1
                                yield ('message', resolved[0], resolved[1]) + item[2:]
                            elif kind == 'schema':
                                schemas[item[1].id] = item[1]
                            elif kind == 'channel':
                                ch = item[1]
                                schema = schemas.get(ch.schema_id)
                                channels[ch.id] = (ch.topic, schema.name if schema else '')
                                if with_boundaries:
                                    yield ('channel', ch, schemas)
                            elif kind == 'metadata' and with_boundaries:
                                yield item
                    except _Damage as error:
                        if self.recover and error.kind == 'corrupt':
                            # (already in damage) nothing intact after it, or not MCAP at all
                            if not any(r.start == error.offset for r in damage):
                                damage.append(DamagedRange(path, error.offset, size, error.reason,
                                                           final=True))
                        else:
                            self._handle_damage(path, error, total)
                            if not self.recover and (error.kind == 'corrupt'
                                                     or self._last_error is not None):
                                return
                finally:
                    if isinstance(mm, mmap.mmap):
                        mm.close()
                    if damage:
                        self.damage.extend(damage)
        if self.damage or self.unattributed:
            parts = [f'{os.path.basename(r.path)} bytes {r.start}-{r.end} ({r.reason})'
                     for r in self.damage]
            if self.unattributed:
                parts.append(f'{self.unattributed} message(s) on channels no intact record describes')
            text = 'skipped damaged data: ' + '; '.join(parts)
            self.problem = f'{self.problem}; {text}' if self.problem else text
            self._warn()

    def _warn(self) -> None:
        if self.warn:
            LOG.warning('%s', self.problem)

    def _handle_damage(self, path: str, damage: _Damage, total: int) -> None:
        claimed = None
        if self._metadata_file is not None:
            claimed = int(self._metadata_file.get('message_count', 0))
        if damage.kind == 'no_footer' and (claimed is None or total >= claimed):
            # Data complete as far as anything claims (an unfinished or reindexed recording).
            if claimed is None:
                self.problem = (f'{path}: not closed properly (no MCAP footer, no '
                                f'metadata.yaml); recovered {total} message(s)')
                self._warn()
            return
        if damage.kind in ('no_footer', 'truncated') and claimed is None:
            self.problem = (f'{path}: {damage.reason}; recovered {total} message(s) before byte '
                            f'{damage.offset} (unfinished recording: no metadata.yaml)')
            self._warn()
            return
        reason = damage.reason
        if claimed is not None and damage.kind != 'corrupt':
            reason += f'; metadata.yaml lists {claimed} message(s)'
        error = BagCorruptError(path, damage.offset, reason, total,
                                hint=RECOVERY_HINT if damage.kind != 'corrupt' else None)
        self.problem = str(error)
        self._last_error = error
        if self.strict:
            raise error
        self._warn()


def _topic_from_channel(ch: Channel, schemas: Dict[int, Schema]) -> md.TopicInfo:
    schema = schemas.get(ch.schema_id)
    try:
        profiles = qos_mod.profiles_from_channel_metadata(ch.metadata.get('offered_qos_profiles',
                                                                          ''))
    except ValueError:
        profiles = []
    return md.TopicInfo(name=ch.topic, type=schema.name if schema else '',
                        serialization_format=ch.message_encoding,
                        offered_qos_profiles=profiles,
                        type_description_hash=ch.metadata.get('topic_type_hash', ''))


def _distro_from_record(record: Optional[Dict[str, str]]) -> str:
    if not record:
        return ''
    if record.get('ROS_DISTRO'):
        return record['ROS_DISTRO']
    text = record.get('serialized_metadata')
    if not text:
        return ''
    try:
        import yaml
        return str((yaml.safe_load(text) or {}).get('ros_distro') or '')
    except Exception:  # a broken record only costs the distro name
        return ''
