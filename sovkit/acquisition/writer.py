"""One MCAP log per drive: ROS 2 schemas, chunked and compressed, never overwriting.

The writer only writes: records arrive encoded, with their times set by the driver. It
closes a chunk and fsyncs when the oldest unflushed durable record (raw bytes, see
:mod:`.queue`) is about to be ``flush_seconds`` old, so a power cut loses at most that
much, and everything before it stays readable (``sov info`` reads truncated logs). After
a write error (ENOSPC, EFBIG, EIO) the file is cut back to the end of the last chunk that
was written whole, so it is a clean prefix that every reader and ``sov recover`` accept.
The cut drops every chunk finalised since the last fsync too: ``topic_counts`` and
``messages`` then go back to what they were at that fsync (what the file holds), and
``cut_back`` says, per topic, what was handed to the writer since and is gone.

The margin kept before ``flush_seconds`` is a decaying estimate of the flush time (the
slowest recent flush, halved at every later flush) plus 80 ms, at most half of
``flush_seconds``: one slow fsync does not make every later batch an fsync, and flushes
forced by the age of raw data come at most twice per ``flush_seconds`` (plus the one right
after a flush that took longer than that).

The chunk indexes the summary needs are kept encoded (``mcap_chunks.PackedChunkIndexes``,
about 230 bytes a chunk instead of a ~620-byte object): a long drive closes two or more
chunks a second, and the writer's memory must stay flat.

Test hooks: ``write_delay`` (seconds per written message, also ``output.write_delay`` in a
rig) makes the writer artificially slow, to exercise the recorder's shedding;
``fsync_delays`` (``output.fsync_delays``) adds ``fsync_delays[n]`` seconds to the n-th
fsync (a slow SD card).
"""

from __future__ import annotations

import contextlib
import errno
import os
import time
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.well_known import SchemaEncoding
from mcap.writer import CompressionType

from sovkit import __version__
from sovkit.acquisition.mcap_chunks import ChunkedWriter
from sovkit.errors import ConfigError, LogExistsError, SchemaError, SovError
from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import msgdef

COMPRESSION = {
    "zstd": CompressionType.ZSTD,
    "lz4": CompressionType.LZ4,
    "none": CompressionType.NONE,
}  # for mcap's Writer
CHUNK_COMPRESSION = {"zstd": "zstd", "lz4": "lz4", "none": ""}  # the same, for ChunkedWriter
PROFILE = "ros2"
FLUSH_SLACK_NS = 80_000_000  # added to the flush estimate: scheduling, and the recorder's 30 ms take interval
FLUSH_DECAY = 0.5  # the estimate falls to this fraction at each faster flush


class WriteError(SovError):
    """The log could not be written (disk full, file size limit, I/O error)."""


def fsync_dir(directory: Path) -> None:
    """Make the entries of ``directory`` durable (a new or renamed file survives a power cut)."""
    fd = os.open(directory, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    try:
        os.fsync(fd)
    except OSError as exc:  # a file system that cannot fsync a directory: nothing more to do
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


class LogWriter:
    """Topic-level MCAP writer; ``with LogWriter(path) as w: w.register(spec); w.write(rec)``."""

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
        flush_seconds: float = 0.5,
        write_delay: float = 0.0,
        durable: Callable[[str], bool] | None = None,
        fsync_delays: Sequence[float] = (),
    ) -> None:
        if compression not in COMPRESSION:
            raise ConfigError(f"compression {compression!r}: allowed {', '.join(COMPRESSION)}")
        self.path = Path(path)
        try:
            self._file: IO[bytes] = open(self.path, "xb")  # noqa: SIM115 - closed in finish()
        except FileExistsError as exc:
            raise LogExistsError(f"{self.path} exists already, not overwriting.") from exc
        except OSError as exc:
            raise WriteError(f"{self.path}: cannot create log ({exc.strerror})") from exc
        try:
            fsync_dir(self.path.parent)  # the new file's name survives a power cut
        except OSError as exc:
            self._file.close()
            with contextlib.suppress(OSError):
                self.path.unlink()
            raise WriteError(f"{self.path}: cannot sync its directory ({exc.strerror})") from exc
        self._mcap = ChunkedWriter(self._file, chunk_size=chunk_size, compression=CHUNK_COMPRESSION[compression])
        self._mcap.start(profile=PROFILE, library=f"sovkit {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._topics: dict[int, str] = {}  # channel id -> topic
        self.flush_ns = int(flush_seconds * 1e9)
        self.write_delay = write_delay
        self.durable = durable
        self._last_flush: int | None = None
        self.unflushed_since: int | None = None  # log time of the oldest durable record not yet fsynced
        self.flushed_offset = self._file.tell()  # end of the last chunk known to be on disk
        self.flush_seconds_max = 0.0  # longest flush + fsync seen
        self.flush_estimate = 0.0  # decaying peak of recent flush times (s)
        self.flushes = 0
        self.fsync_delays = tuple(fsync_delays)
        self.final_size = 0
        self.messages = 0
        self.topic_counts: dict[str, int] = {}
        self._flushed_counts: dict[str, int] = {}  # topic_counts at the last fsync
        self._flushed_messages = 0
        self.cut_back: dict[str, int] = {}  # after a failure: records handed over since the last fsync, gone
        self.finished = False
        self.failed: str = ""

    # registration ---------------------------------------------------------------------

    def register(self, spec: TopicSpec) -> int:
        """Register a topic (and its schema once); returns the channel id."""
        if spec.topic in self._channels:
            return self._channels[spec.topic]
        schema_id = self._schemas.get(spec.schema_name)
        if schema_id is None:
            schema_id = self._mcap.register_schema(
                spec.schema_name, SchemaEncoding.ROS2, msgdef(spec.schema_name).encode()
            )
            self._schemas[spec.schema_name] = schema_id
        channel = self._mcap.register_channel(spec.topic, spec.message_encoding, schema_id)
        self._channels[spec.topic] = channel
        self._topics[channel] = spec.topic
        return channel

    # data -----------------------------------------------------------------------------

    def write(self, record: Record) -> None:
        """Write one record to its registered topic."""
        self.write_many((record,))

    def write_many(self, records: Iterable[Record]) -> None:
        """Write records; the topic must be registered. Raises WriteError on I/O failure.

        The batch goes to the MCAP writer in one call (its message path is vectorised, see
        :mod:`.mcap_chunks`); counts are per batch.
        """
        if self.failed:
            raise WriteError(f"{self.path}: not writable after an earlier failure ({self.failed})")
        batch = records if isinstance(records, list | tuple) else list(records)
        if not batch:
            return
        topics, log_times, publish_times, datas, sequences = zip(*batch, strict=True)  # one C-level pass
        try:
            chans = list(map(self._channels.__getitem__, topics))
        except KeyError as exc:
            raise SchemaError(f"{self.path}: topic {exc.args[0]!r} was not registered") from exc
        durable = self.durable
        if durable is not None and self.unflushed_since is None:
            self.unflushed_since = next((r.log_time for r in batch if durable(r.topic)), None)
        mcap = self._mcap
        try:
            mcap.add_messages(chans, log_times, publish_times, sequences, datas)
        except OSError as exc:
            self._count(Counter(chans[: mcap.added]))
            self._fail(exc)
        self._count(mcap.batch_counts)
        if self.write_delay:
            time.sleep(self.write_delay * len(batch))

    def _count(self, per_channel: Counter[int]) -> None:
        """Add written messages (counts by channel id) to the per-topic counts."""
        counts, topics = self.topic_counts, self._topics
        for ch, k in per_channel.items():
            topic = topics[ch]
            counts[topic] = counts.get(topic, 0) + k
        self.messages += sum(per_channel.values())

    def maybe_flush(self, now_ns: int) -> bool:
        """Close the open chunk and fsync when due; True when it flushed.

        With ``durable`` set: when the oldest unflushed durable record will be
        ``flush_seconds`` old by the time the fsync is done (see :meth:`margin_ns`).
        Otherwise every ``flush_seconds`` of ``now_ns``.
        """
        if self.durable is not None:
            since = self.unflushed_since
            margin = self.margin_ns()
            if since is not None and now_ns - since >= self.flush_ns - margin:
                self.flush()
                return True
            return False
        if self._last_flush is None:
            self._last_flush = now_ns
        elif now_ns - self._last_flush >= self.flush_ns:
            self.flush()
            self._last_flush = now_ns
            return True
        return False

    def margin_ns(self) -> int:
        """How long before ``flush_seconds`` a flush starts: the flush estimate + 80 ms, at most half of it."""
        return min(int(self.flush_estimate * 1e9) + FLUSH_SLACK_NS, self.flush_ns // 2)

    def flush(self) -> None:
        """Close the open chunk, write it and fsync the file."""
        t = time.perf_counter()
        try:
            self._mcap.flush()
            os.fsync(self._file.fileno())
            if self.flushes < len(self.fsync_delays):
                time.sleep(self.fsync_delays[self.flushes])  # test hook: a slow fsync
            self.flushed_offset = self._file.tell()
        except OSError as exc:
            self._fail(exc)
        self._flushed_counts = dict(self.topic_counts)
        self._flushed_messages = self.messages
        self.unflushed_since = None
        self.flushes += 1
        took = time.perf_counter() - t
        self.flush_seconds_max = max(self.flush_seconds_max, took)
        self.flush_estimate = max(took, self.flush_estimate * FLUSH_DECAY)

    @property
    def size(self) -> int:
        """Bytes in the file so far (without the open chunk)."""
        if self.failed:
            return self.flushed_offset
        if self._file.closed:
            return self.final_size
        return self._file.tell()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A metadata record (string key/values)."""
        try:
            self._mcap.add_metadata(name, {k: str(v) for k, v in data.items()})
        except OSError as exc:
            self._fail(exc)

    def add_attachment(self, name: str, media_type: str, data: bytes, log_time: int) -> None:
        """An attachment (config file, DBC, calibration)."""
        try:
            self._mcap.add_attachment(log_time, log_time, name, media_type, data)
        except OSError as exc:
            self._fail(exc)

    def _fail(self, exc: OSError) -> None:
        self.failed = f"{exc.strerror or exc}"
        self._close_clean()
        raise WriteError(
            f"{self.path}: write failed ({self.failed}); everything up to the last flushed chunk is kept and readable"
        ) from exc

    def _close_clean(self) -> None:
        """After a failure: close, cut the file back to the last fsync, and count only what it still holds."""
        self.finished = True
        with contextlib.suppress(OSError):
            self._file.close()
        with contextlib.suppress(OSError):
            if self.path.stat().st_size > self.flushed_offset:
                os.truncate(self.path, self.flushed_offset)
        flushed = self._flushed_counts
        for topic, n in self.topic_counts.items():
            if n > flushed.get(topic, 0):
                self.cut_back[topic] = self.cut_back.get(topic, 0) + n - flushed.get(topic, 0)
        self.topic_counts = dict(flushed)
        self.messages = self._flushed_messages

    # end ------------------------------------------------------------------------------

    def finish(self) -> None:
        """Write the summary and close; after a write failure just close the file."""
        if self.finished:
            return
        self.finished = True
        try:
            if not self.failed:
                self._mcap.finish()
                self._file.flush()
                os.fsync(self._file.fileno())
                self.final_size = self.flushed_offset = self._file.tell()
        except OSError as exc:
            self.failed = f"{exc.strerror or exc}"
            self._close_clean()
            raise WriteError(f"{self.path}: could not write the summary ({self.failed})") from exc
        finally:
            with contextlib.suppress(OSError):
                self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.finish()
