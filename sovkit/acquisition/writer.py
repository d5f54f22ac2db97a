"""One MCAP log per drive: ROS 2 schemas, chunked and compressed, never overwriting.

The writer only writes: records arrive encoded, with their times set by the driver. It
closes a chunk and fsyncs at least every ``flush_seconds``, so a power cut loses at most
that much, and everything before it stays readable (``sov info`` reads truncated logs).
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterable
from pathlib import Path
from types import TracebackType
from typing import IO

from mcap.well_known import SchemaEncoding
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from sovkit import __version__
from sovkit.errors import ConfigError, LogExistsError, SchemaError, SovError
from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import msgdef

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
PROFILE = "ros2"


class WriteError(SovError):
    """The log could not be written (disk full, file size limit, I/O error)."""


class LogWriter:
    """Topic-level MCAP writer; ``with LogWriter(path) as w: w.register(spec); w.write(rec)``."""

    def __init__(
        self,
        path: str | Path,
        *,
        compression: str = "zstd",
        chunk_size: int = 1 << 20,
        flush_seconds: float = 1.0,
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
        self._mcap = McapWriter(self._file, chunk_size=chunk_size, compression=COMPRESSION[compression])
        self._mcap.start(profile=PROFILE, library=f"sovkit {__version__}")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self.flush_ns = int(flush_seconds * 1e9)
        self._last_flush: int | None = None
        self.messages = 0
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
        return channel

    # data -----------------------------------------------------------------------------

    def write(self, record: Record) -> None:
        """Write one record to its registered topic."""
        self.write_many((record,))

    def write_many(self, records: Iterable[Record]) -> None:
        """Write records; the topic must be registered. Raises WriteError on I/O failure."""
        channels = self._channels
        add = self._mcap.add_message
        n = 0
        try:
            for r in records:
                add(channels[r.topic], r.log_time, r.data, r.publish_time, r.sequence)
                n += 1
        except KeyError as exc:
            raise SchemaError(f"{self.path}: topic {exc.args[0]!r} was not registered") from exc
        except OSError as exc:
            self._fail(exc)
        self.messages += n

    def maybe_flush(self, now_ns: int) -> None:
        """Close the open chunk and fsync if ``flush_seconds`` have passed."""
        if self._last_flush is None:
            self._last_flush = now_ns
        elif now_ns - self._last_flush >= self.flush_ns:
            self.flush()
            self._last_flush = now_ns

    def flush(self) -> None:
        """Close the open chunk, write it and fsync the file."""
        try:
            self._mcap.flush()  # type: ignore[no-untyped-call]
            os.fsync(self._file.fileno())
        except OSError as exc:
            self._fail(exc)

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
        raise WriteError(
            f"{self.path}: write failed ({self.failed}); everything up to the last flushed chunk is kept and readable"
        ) from exc

    # end ------------------------------------------------------------------------------

    def finish(self) -> None:
        """Write the summary and close; after a write failure just close the file."""
        if self.finished:
            return
        self.finished = True
        try:
            if not self.failed:
                self._mcap.finish()  # type: ignore[no-untyped-call]
                self._file.flush()
                os.fsync(self._file.fileno())
        except OSError as exc:
            self.failed = f"{exc.strerror or exc}"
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
