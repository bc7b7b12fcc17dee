"""The graph served live to Foxglove (its WebSocket protocol, through foxglove-sdk), without ROS.

LiveServer: one server and its channels by topic. A ROS topic is advertised with its ROS 2 schema
(the installed .msg text, as the bags carry it: bag.schema.message_definition) and its messages are
forwarded as the CDR bytes they arrived in: nothing is decoded on that path. A latched channel
(the transient-local topics and the bridge's own robot description and scene) keeps its last
message and logs it again whenever a client subscribes, since the SDK replays nothing itself.

Never holding the graph back: log() only queues, per client (message_backlog_size); a client that
reads too slowly, or not at all, loses its oldest data messages (the SDK logs each drop), and
neither changes what the others get. Such a client keeps the SDK's stop() waiting for ever: close()
gives up after its timeout (the bridge node then exits without the SDK's exit hook).

PackageAssets serves the URDF's package:// meshes (the 'assets' capability: Foxglove's URDF layer
fetches them through the connection) from one folder, and nothing outside it.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Callable, Dict, Optional, Tuple

import foxglove
from foxglove.websocket import ServerListener

from regolith_bringup.bag.schema import DefinitionNotFoundError, message_definition

ROS_ENCODING = "cdr"  # what rmw serializes to and Foxglove decodes with the ros2msg schema


class PackageAssets:
    """An asset handler: `prefix`/<rel> -> the bytes of root/<rel>, None for any other URI, a file that
    is not there, or one that resolves outside root (.., links); refusals go to warn()."""

    def __init__(self, prefix: str, root: Path, warn: Callable[[str], None] = lambda text: None):
        self.prefix = prefix.rstrip("/") + "/"
        self.root = Path(root).resolve()
        self.warn = warn

    def path(self, uri: str) -> Optional[Path]:
        if not uri.startswith(self.prefix):
            return None
        path = (self.root / uri[len(self.prefix):]).resolve()
        if not path.is_relative_to(self.root):
            self.warn(f"refused asset {uri!r}: outside {self.root}")
            return None
        return path if path.is_file() else None

    def __call__(self, uri: str) -> Optional[bytes]:
        path = self.path(uri)
        return path.read_bytes() if path is not None else None


class LiveServer:
    """A Foxglove WebSocket server on host:port (0: any free port; `.port` says which) in a context of
    its own (several servers in one process do not share channels). clock() is the log time (ns) of
    a message given none and of a latched one sent again (the node's clock: sim time with
    use_sim_time); backlog: messages queued per client."""

    def __init__(self, host: str = "127.0.0.1", port: int = 8765, *, name: str = "regolith",
                 backlog: int = 256, assets: Optional[Callable[[str], Optional[bytes]]] = None,
                 clock: Callable[[], int] = time.time_ns):
        self.clock = clock
        self._context = foxglove.Context()
        self._channels: Dict[str, object] = {}  # topic -> foxglove channel (raw or typed)
        self._latched: Dict[int, Tuple[object, object]] = {}  # channel id -> (channel, its last message)
        self._latched_ids: set = set()
        self._lock = threading.Lock()  # on_subscribe runs on the server's thread
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self._context,
                                             server_listener=_Listener(self), asset_handler=assets,
                                             message_backlog_size=backlog)

    @property
    def port(self) -> int:
        return self._server.port

    def advertise(self, topic: str, type_name: str, *, latched: bool = False) -> bool:
        """A channel for the ROS topic of type 'pkg/msg/T' (its full .msg text as schema). False if
        its definition is not installed (nothing to decode it with), or the topic is taken."""
        if topic in self._channels:
            return False
        try:
            encoding, text = message_definition(type_name)
        except (DefinitionNotFoundError, ValueError):
            return False
        schema = foxglove.Schema(name=type_name, encoding=encoding, data=text.encode())
        self.add(topic, foxglove.Channel(topic, message_encoding=ROS_ENCODING, schema=schema,
                                         context=self._context), latched=latched)
        return True

    def typed(self, topic: str, channel_class, *, latched: bool = False):
        """A channel of a Foxglove message type (foxglove.channels.FrameTransformsChannel, ...)."""
        return self.add(topic, channel_class(topic, context=self._context), latched=latched)

    def add(self, topic: str, channel, *, latched: bool = False):
        with self._lock:
            self._channels[topic] = channel
            if latched:
                self._latched_ids.add(channel.id())
        return channel

    def has_sinks(self, topic: str) -> bool:
        """Whether a client listens on the topic: work done for it alone can be skipped otherwise."""
        channel = self._channels.get(topic)
        return channel is not None and channel.has_sinks()

    def forward(self, topic: str, data, log_time_ns: Optional[int] = None) -> None:
        """One message (bytes for a ROS channel, a foxglove message for a typed one) to whoever
        listens; kept for the late subscribers if the channel is latched."""
        channel = self._channels[topic]
        if channel.id() in self._latched_ids:
            with self._lock:
                self._latched[channel.id()] = (channel, data)
        if channel.has_sinks():
            channel.log(data, log_time=self.clock() if log_time_ns is None else log_time_ns)

    def latched(self, topic: str):
        """The last message of a latched topic (None before the first)."""
        channel = self._channels.get(topic)
        entry = self._latched.get(channel.id()) if channel is not None else None
        return entry[1] if entry is not None else None

    def resend(self, channel_id: int) -> None:
        """A latched channel's last message again (to every subscriber: a repeat of it is harmless).
        Until the one sent is still the last: a newer one forwarded meanwhile may have gone out
        before it (no lock is held while logging: the SDK's own locks are taken there)."""
        sent = None
        while True:
            with self._lock:
                entry = self._latched.get(channel_id)
            if entry is None or entry is sent:
                return
            entry[0].log(entry[1], log_time=self.clock())
            sent = entry

    def close(self, timeout: float = 5.0) -> bool:
        """Stop serving; False if the server had not stopped within `timeout` s. The SDK's stop()
        does not return while a client that reads nothing holds a full outbox (a bridge in a graph
        with such a client hung on SIGINT), so it runs on a thread of its own and is given `timeout`;
        otherwise it takes milliseconds."""
        stopper = threading.Thread(target=self._server.stop, name="foxglove-stop", daemon=True)
        stopper.start()
        stopper.join(timeout)
        for channel in self._channels.values():
            channel.close()
        self._channels.clear()
        return not stopper.is_alive()


class _Listener(ServerListener):
    """The server's callbacks (on its own thread; the protocol's defaults ignore the rest): a new
    subscriber of a latched channel gets its last message."""

    def __init__(self, live: LiveServer):
        self.live = live

    def on_subscribe(self, client, channel) -> None:
        self.live.resend(channel.id)


class ForwardLog(logging.Handler):
    """The SDK's log records (Python logging, logger 'foxglove': clients connecting, bad client
    messages, full outboxes) to a node's logger by level (its debug, info, warning, error), each text
    at most once per `repeat_s` (a vanished client makes the same error for every message)."""

    def __init__(self, debug, info, warning, error, repeat_s: float = 10.0):
        super().__init__()
        self.debug, self.info, self.warning, self.error = debug, info, warning, error
        self._last: Dict[str, float] = {}
        self._repeat_s = repeat_s

    def emit(self, record: logging.LogRecord) -> None:
        try:
            text = record.getMessage()
            now = time.monotonic()
            if now - self._last.get(text, -self._repeat_s) < self._repeat_s:
                return
            if len(self._last) > 1000:
                self._last.clear()
            self._last[text] = now
            text = f"foxglove: {text}"
            # one call site per level: rclpy refuses two severities from one line
            if record.levelno >= logging.ERROR:
                self.error(text)
            elif record.levelno >= logging.WARNING:
                self.warning(text)
            elif record.levelno >= logging.INFO:
                self.info(text)
            else:
                self.debug(text)
        except Exception:  # a log record must never break the server's thread
            self.handleError(record)
