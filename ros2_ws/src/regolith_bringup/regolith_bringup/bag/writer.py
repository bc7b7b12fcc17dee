"""BagWriter: a rosbag2 (Jazzy) bag directory with one MCAP file, as `ros2 bag record` writes it.

Layout: ``<dir>/<name>_0.mcap`` (<name> = the directory's base name) and, once closed,
``<dir>/metadata.yaml`` (version 9). The MCAP file has profile ``ros2``; one Schema per type
(name ``pkg/msg/Type``, encoding ``ros2msg``, the full definition with dependencies); one Channel
per topic (encoding ``cdr``, metadata ``offered_qos_profiles`` + ``topic_type_hash``); Message
records with log_time = receive time and publish_time = send time; chunks with message indexes,
the summary (schemas, channels, Statistics, chunk and metadata indexes, summary offsets) and the
``rosbag2`` Metadata record holding ``serialized_metadata``.

Defaults follow rosbag2_storage_mcap's own defaults (storage preset "none"): chunked, 768 KiB
chunks, no compression. Unlike rosbag2 we keep chunk CRCs on, so that a damaged chunk is detected
instead of read back as garbage.

Crash safety: a chunk is written out whenever it is full and at least every `flush_interval`
seconds (call maybe_flush() from a timer when messages are rare), so a writer killed mid-run
leaves an MCAP file that is complete up to its last written chunk; BagReader recovers such a
file and ``ros2 bag reindex`` writes its metadata.yaml.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Dict, List, Optional

from . import metadata as md
from . import qos as qos_mod
from .errors import BagError
from .schema import DefinitionNotFoundError, message_definition, normalize_type_name, type_hash

DEFAULT_CHUNK_SIZE = 768 * 1024  # mcap::DefaultChunkSize, rosbag2's default
DEFAULT_FLUSH_INTERVAL = 1.0     # seconds: bound on what a crash can lose
# rosbag2_storage_mcap storage presets -> (chunked, compression, chunk size)
STORAGE_PRESETS = {
    'none': (True, 'none', DEFAULT_CHUNK_SIZE),
    'fastwrite': (False, 'none', DEFAULT_CHUNK_SIZE),
    'zstd_fast': (True, 'zstd', DEFAULT_CHUNK_SIZE),
    'zstd_small': (True, 'zstd', 4 * 1024 * 1024),
}
COMPRESSIONS = ('none', 'lz4', 'zstd')


def _library_id() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        mcap_version = version('mcap')
    except PackageNotFoundError:
        mcap_version = '?'
    return f'regolith_bringup (mcap-python {mcap_version})'


def _mcap_compression(name: str):
    import mcap.writer as mw
    if name == 'none':
        return mw.CompressionType.NONE
    if name == 'lz4':
        if mw.lz4 is None:
            raise BagError("lz4 compression needs the 'lz4' Python package")
        return mw.CompressionType.LZ4
    if name == 'zstd':
        if mw.zstandard is None:  # a dependency of mcap: reading zstd chunks needs it too
            raise BagError("zstd compression needs the 'zstandard' Python package")
        return mw.CompressionType.ZSTD
    raise BagError(f"unknown compression '{name}' (one of {', '.join(COMPRESSIONS)})")


class BagWriter:
    """Writes one bag directory. Use as a context manager or call close().

    Not for concurrent writers to the same directory; the methods are thread-safe.
    """

    def __init__(self, directory: str, *, chunk_size: Optional[int] = None,
                 compression: Optional[str] = None, chunked: Optional[bool] = None,
                 storage_preset_profile: str = 'none',
                 flush_interval: Optional[float] = DEFAULT_FLUSH_INTERVAL,
                 custom_data: Optional[Dict[str, str]] = None):
        import mcap.writer as mw

        if storage_preset_profile not in STORAGE_PRESETS:
            raise BagError(f"unknown MCAP storage preset profile '{storage_preset_profile}' "
                           f"(valid options are {', '.join(repr(p) for p in STORAGE_PRESETS)})")
        p_chunked, p_compression, p_chunk_size = STORAGE_PRESETS[storage_preset_profile]
        chunked = p_chunked if chunked is None else chunked
        compression = p_compression if compression is None else compression
        chunk_size = p_chunk_size if chunk_size is None else int(chunk_size)

        self.directory = os.path.abspath(directory)
        if os.path.exists(self.directory):
            if not os.path.isdir(self.directory) or os.listdir(self.directory):
                raise BagError(f"Output folder '{directory}' already exists.")
        else:
            try:
                os.makedirs(self.directory)
            except OSError as e:
                raise BagError(f"cannot create output folder '{directory}': {e.strerror}") from None
        self.name = os.path.basename(os.path.normpath(self.directory))
        self.relative_path = f'{self.name}_0.mcap'
        self.path = os.path.join(self.directory, self.relative_path)
        self.custom_data = dict(custom_data or {})
        self.flush_interval = flush_interval
        self.compression = compression

        self._lock = threading.RLock()
        self._stream = open(self.path, 'wb')
        self._mcap = mw.Writer(
            self._stream, chunk_size=chunk_size, compression=_mcap_compression(compression),
            index_types=mw.IndexType.ALL, repeat_channels=True, repeat_schemas=True,
            use_chunking=chunked, use_statistics=True, use_summary_offsets=True,
            enable_crcs=True)
        self._mcap.start(profile='ros2', library=_library_id())
        self._stream.flush()
        self._schema_ids: Dict[str, int] = {}
        self._channels: Dict[str, int] = {}
        self._topics: Dict[str, md.TopicInfo] = {}
        self._start_ns: Optional[int] = None
        self._end_ns = 0
        self._message_count = 0
        self._last_flush = time.monotonic()
        self._unflushed = 0
        self.closed = False

    # --- topics ----------------------------------------------------------------------------

    def add_topic(self, name: str, type_name: str, *,
                  offered_qos_profiles: Optional[List[dict]] = None,
                  type_description_hash: Optional[str] = None,
                  serialization_format: str = 'cdr',
                  definition: Optional[tuple] = None) -> md.TopicInfo:
        """Register a topic (a Channel, and its type's Schema if new). Idempotent for the same
        name and type. `definition` = (encoding, text) overrides the installed .msg lookup."""
        type_name = normalize_type_name(type_name)
        with self._lock:
            self._check_open()
            if name in self._topics:
                existing = self._topics[name]
                if existing.type != type_name:
                    raise BagError(f"topic '{name}' is already in the bag with type "
                                   f"'{existing.type}', not '{type_name}'")
                return existing
            if type_name not in self._schema_ids:
                if definition is None:
                    try:
                        definition = message_definition(type_name)
                    except DefinitionNotFoundError as e:
                        raise BagError(f"cannot record '{name}': no message definition for "
                                       f"'{type_name}' ({e})") from None
                encoding, text = definition
                self._schema_ids[type_name] = self._mcap.register_schema(
                    name=type_name, encoding=encoding, data=text.encode('utf-8'))
            profiles = [qos_mod.profile_from_stored(p) for p in (offered_qos_profiles or [])]
            thash = type_description_hash or type_hash(type_name) or ''
            self._channels[name] = self._mcap.register_channel(
                topic=name, message_encoding=serialization_format,
                schema_id=self._schema_ids[type_name],
                metadata={'offered_qos_profiles': qos_mod.profiles_to_channel_metadata(profiles),
                          'topic_type_hash': thash})
            info = md.TopicInfo(name=name, type=type_name,
                                serialization_format=serialization_format,
                                offered_qos_profiles=profiles, type_description_hash=thash)
            self._topics[name] = info
            return info

    @property
    def topics(self) -> Dict[str, md.TopicInfo]:
        return dict(self._topics)

    @property
    def message_count(self) -> int:
        return self._message_count

    # --- messages --------------------------------------------------------------------------

    def write(self, topic: str, data: bytes, log_time: int, publish_time: Optional[int] = None,
              sequence: int = 0) -> None:
        """Append one serialized message. log_time: receive time (ns), publish_time: send time
        (ns; defaults to log_time)."""
        with self._lock:
            self._check_open()
            channel = self._channels.get(topic)
            if channel is None:
                raise BagError(f"unknown topic '{topic}': call add_topic() first")
            log_time = int(log_time)
            self._mcap.add_message(channel_id=channel, log_time=log_time, data=bytes(data),
                                   publish_time=log_time if publish_time is None
                                   else int(publish_time), sequence=int(sequence) & 0xFFFFFFFF)
            self._topics[topic].message_count += 1
            self._message_count += 1
            if self._start_ns is None or log_time < self._start_ns:
                self._start_ns = log_time
            if log_time > self._end_ns:
                self._end_ns = log_time
            self._unflushed += 1
            if self.flush_interval is not None and \
                    time.monotonic() - self._last_flush >= self.flush_interval:
                self._flush_locked()

    def maybe_flush(self) -> None:
        """Flush if flush_interval has passed since the last flush (call from a timer)."""
        with self._lock:
            if not self.closed and self._unflushed and self.flush_interval is not None and \
                    time.monotonic() - self._last_flush >= self.flush_interval:
                self._flush_locked()

    def flush(self) -> None:
        """Write out the chunk in progress and flush the file to the OS."""
        with self._lock:
            if not self.closed:
                self._flush_locked()

    def _flush_locked(self) -> None:
        self._mcap.flush()  # finalizes the open chunk (+ its message indexes), flushes the stream
        self._last_flush = time.monotonic()
        self._unflushed = 0

    # --- closing ---------------------------------------------------------------------------

    def metadata(self) -> dict:
        start = self._start_ns or 0
        files = [md.FileInfo(path=self.relative_path, starting_time_ns=start,
                             duration_ns=(self._end_ns - start) if self._message_count else 0,
                             message_count=self._message_count)]
        return md.build_metadata(list(self._topics.values()), files,
                                 custom_data=self.custom_data)

    def close(self) -> dict:
        """Finish the MCAP file (summary, statistics, rosbag2 metadata record) and write
        metadata.yaml. Returns the metadata. Safe to call twice."""
        with self._lock:
            if self.closed:
                return self.metadata()
            meta = self.metadata()
            try:
                self._mcap.add_metadata(
                    'rosbag2', {'serialized_metadata': md.serialized_metadata(meta)})
                self._mcap.finish()
                self._stream.flush()
                os.fsync(self._stream.fileno())
            finally:
                self._stream.close()
                self.closed = True
            md.write_metadata_file(self.directory, meta)
            return meta

    def _check_open(self) -> None:
        if self.closed:
            raise BagError(f'bag {self.directory} is closed')

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        self.close()
        return False


def finalize_mcap(path: str, metadata: Optional[dict] = None, keep: Optional[str] = None) -> int:
    """Rewrite an .mcap file that has no summary (unfinished or truncated) or is damaged as a
    complete one: every readable Schema, Channel and Message (a damaged chunk skipped, the intact
    ones after it kept: BagReader's recovery), in order, then the summary and, when given, the
    `rosbag2` metadata record. Returns the number of messages kept. The file is replaced
    atomically, the original moved to `keep` when given; on any error it stays untouched."""
    import mcap.writer as mw

    from .reader import BagReader

    reader = BagReader(path, warn=False, recover=True)
    tmp = path + '.finalizing'
    count = 0
    with open(tmp, 'wb') as out:
        w = mw.Writer(out, chunk_size=DEFAULT_CHUNK_SIZE, compression=mw.CompressionType.NONE,
                      index_types=mw.IndexType.ALL, enable_crcs=True)
        w.start(profile='ros2', library=_library_id())
        schema_ids: Dict[int, int] = {}
        channel_ids: Dict[str, int] = {}
        for item in reader._items(with_boundaries=True):
            if item[0] == 'channel':
                ch, schemas = item[1], item[2]
                if ch.topic in channel_ids:
                    continue
                schema = schemas.get(ch.schema_id)
                sid = 0
                if schema is not None:
                    if schema.id not in schema_ids:
                        schema_ids[schema.id] = w.register_schema(
                            name=schema.name, encoding=schema.encoding, data=schema.data)
                    sid = schema_ids[schema.id]
                channel_ids[ch.topic] = w.register_channel(
                    topic=ch.topic, message_encoding=ch.message_encoding, schema_id=sid,
                    metadata=ch.metadata)
            elif item[0] == 'message':
                _, topic, _type, log_time, publish_time, data = item
                w.add_message(channel_id=channel_ids[topic], log_time=log_time,
                              data=data, publish_time=publish_time)
                count += 1
        if metadata is not None:
            w.add_metadata('rosbag2', {'serialized_metadata': md.serialized_metadata(metadata)})
        w.finish()
        out.flush()
        os.fsync(out.fileno())
    if keep is not None:
        os.replace(path, keep)
    os.replace(tmp, path)
    return count
