"""Live view: what the recorder writes, also served to Foxglove over its WebSocket protocol.

The recorder calls a :class:`RecordListener` with each batch after writing it. The
Foxglove listener only puts the batch on a bounded queue (``put_nowait``): a full queue drops
the batch on the live side and counts it, so serving never slows or blocks the log. A
separate thread takes batches off the queue and logs them on foxglove-sdk channels (same
topics, ``ros2msg`` schemas and CDR payloads as the log); the SDK's server sends them to the
clients that subscribed. foxglove-sdk is imported by :meth:`FoxgloveLive.start` only.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from sovkit.errors import DependencyError, DeviceError
from sovkit.extras import install_hint
from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import msgdef

log = logging.getLogger(__name__)


class RecordListener(Protocol):
    """Gets what the recorder writes; both calls must return at once (never block)."""

    def on_specs(self, specs: Sequence[TopicSpec]) -> None:
        """The topics of the recording, before the first record."""

    def on_records(self, batch: Sequence[Record]) -> None:
        """One batch, after the writer took it."""


@dataclass
class LiveStats:
    """What the live side did."""

    batches_served: int = 0
    records_served: int = 0
    batches_dropped: int = 0
    records_dropped: int = 0
    unknown_topic: int = 0  # records of topics not announced by on_specs


class FoxgloveLive:
    """A Foxglove WebSocket server fed through a bounded queue by its own thread."""

    def __init__(self, *, host: str = "127.0.0.1", port: int = 8765, queue_batches: int = 256) -> None:
        self.host, self.port = host, port
        self.stats = LiveStats()
        self._queue: queue.Queue[Sequence[Record] | None] = queue.Queue(maxsize=queue_batches)
        self._channels: dict[str, Any] = {}
        self._server: Any = None
        self._context: Any = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    def start(self, specs: Sequence[TopicSpec] = ()) -> None:
        """Create a channel for each of ``specs``, then start the server (port 0: any free port, see :attr:`port`).

        Give every topic here, before a client can connect: foxglove-sdk (0.30) sends a channel's
        advertisement before it registers the channel with the connected client, so a client that
        subscribes at once to a channel created while it is connected can be told "Unknown channel
        ID" and never get that topic (seen: no camera frame in a drive, under load). Channels that
        exist when a client connects are registered before its messages are read.
        """
        try:
            import foxglove
        except ImportError as exc:
            raise DependencyError(f"--live needs foxglove-sdk, not installed: {install_hint('live')}") from exc
        self._context = foxglove.Context()
        self.on_specs(specs)
        try:
            self._server = foxglove.start_server(
                name="sov record", host=self.host, port=self.port, context=self._context
            )
        except Exception as exc:  # the SDK raises RuntimeError for a taken port
            raise DeviceError(f"cannot serve Foxglove live view on {self.host}:{self.port}: {exc}") from exc
        self.port = int(self._server.port)
        self._thread = threading.Thread(target=self._serve, name="sov-live", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        """What to open in Foxglove (Open connection -> Foxglove WebSocket)."""
        return f"ws://{self.host}:{self.port}"

    def on_specs(self, specs: Sequence[TopicSpec]) -> None:
        """Create one channel per topic with the log's schema (topics given to :meth:`start` are kept)."""
        import foxglove

        for spec in specs:
            if spec.topic in self._channels:
                continue
            schema = foxglove.Schema(name=spec.schema_name, encoding="ros2msg", data=msgdef(spec.schema_name).encode())
            self._channels[spec.topic] = foxglove.Channel(
                spec.topic, schema=schema, message_encoding=spec.message_encoding, context=self._context
            )

    def subscribed(self, topic: str) -> bool:
        """Whether a connected client subscribed to ``topic``."""
        channel = self._channels.get(topic)
        return channel is not None and bool(channel.has_sinks())

    def on_records(self, batch: Sequence[Record]) -> None:
        """Queue the batch, or drop and count it when the server side lags."""
        try:
            self._queue.put_nowait(batch)
        except queue.Full:
            self.stats.batches_dropped += 1
            self.stats.records_dropped += len(batch)

    def _serve(self) -> None:
        try:
            while (batch := self._next()) is not None:
                self._log(batch)
        except Exception:  # the live view ends; the recording never waits for it
            log.exception("live view failed; recording continues without it")

    def _next(self) -> Sequence[Record] | None:
        """The next batch; None at the end marker, or once stop() was called and the queue is empty."""
        while True:
            try:
                return self._queue.get(timeout=0.1)
            except queue.Empty:
                if self._stopping.is_set():
                    return None

    def _log(self, batch: Sequence[Record]) -> None:
        for r in batch:
            channel = self._channels.get(r.topic)
            if channel is None:
                self.stats.unknown_topic += 1
                continue
            channel.log(r.data, log_time=r.log_time)
        self.stats.batches_served += 1
        self.stats.records_served += len(batch)

    def stop(self, timeout: float = 5.0) -> None:
        """Serve what is queued (for at most ``timeout``), then stop the server; never waits on a full queue."""
        if self._thread is not None:
            self._stopping.set()
            with contextlib.suppress(queue.Full):
                self._queue.put_nowait(None)
            self._thread.join(timeout)
            self._thread = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        for ch in self._channels.values():
            ch.close()
        self._channels.clear()
