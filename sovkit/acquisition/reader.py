"""Read a log in file order, also when it was cut short (power loss, full disk).

A summary section is not needed: schemas, channels, messages, metadata and attachments
are taken as they appear, and a truncated tail ends the iteration with ``truncated`` set
instead of an exception, so everything written before the cut is still usable. Only what a
cut produces counts as truncation: the reader ran out of bytes (mcap's ``EndOfFile`` or a
short ``struct`` read) at the end of the file, or the bytes after the failing record are
all zero (a power cut can leave allocated blocks unwritten). Anything else (a damaged chunk, an I/O
error) is a :class:`LogFormatError` that names the offset and the cause.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

from mcap.exceptions import EndOfFile
from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from sovkit.errors import LogFormatError


@dataclass
class LogContents:
    """Things other than messages, collected while reading."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[Attachment] = field(default_factory=list)
    truncated: bool = False
    truncation: str = ""
    has_footer: bool = False

    def topic_of(self, channel_id: int) -> str:
        """Topic name of a channel id."""
        return self.channels[channel_id].topic

    def schema_name(self, channel_id: int) -> str:
        """Schema name of a channel id ('' when schemaless)."""
        schema = self.schemas.get(self.channels[channel_id].schema_id)
        return schema.name if schema else ""


class LogReader:
    """``for channel, message in LogReader(path).messages(): ...`` in file order."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        if not self.path.is_file():
            raise LogFormatError(f"{self.path}: no such log")
        self.contents = LogContents()

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[Channel, Message]]:
        """Messages of ``topics`` (default: all) as (channel, message), file order."""
        wanted = None if topics is None else set(topics)
        c = self.contents
        keep: dict[int, Channel] = {}
        with self.path.open("rb") as f:
            reader = StreamReader(f, validate_crcs=False)
            it = iter(reader.records)
            started = False
            while True:
                try:
                    rec = next(it)
                except StopIteration:
                    return
                except (EndOfFile, struct.error) as exc:
                    if started and _at_end(f):  # the file ends inside a record: a cut
                        c.truncated, c.truncation = True, f"{type(exc).__name__}: {exc}"
                        return
                    raise _damaged(self.path, f, exc, started) from exc
                except Exception as exc:  # mcap, zstd, lz4 or OS errors on bytes that are there
                    if started and _zero_tail(f):  # a power cut can leave the last blocks zero-filled
                        c.truncated, c.truncation = True, f"zero-filled tail: {type(exc).__name__}: {exc}"
                        return
                    raise _damaged(self.path, f, exc, started) from exc
                started = True
                if isinstance(rec, Message):
                    ch = keep.get(rec.channel_id)
                    if ch is not None:
                        yield ch, rec
                elif isinstance(rec, Schema):
                    c.schemas[rec.id] = rec
                elif isinstance(rec, Channel):
                    c.channels[rec.id] = rec
                    if wanted is None or rec.topic in wanted:
                        keep[rec.id] = rec
                elif isinstance(rec, Metadata):
                    c.metadata[rec.name] = dict(rec.metadata)
                elif isinstance(rec, Attachment):
                    c.attachments.append(rec)
                elif isinstance(rec, Footer):
                    c.has_footer = True


def _at_end(f: BinaryIO) -> bool:
    """True if nothing is left to read after the failed record."""
    try:
        return f.read(1) == b""
    except OSError:
        return False


def _zero_tail(f: BinaryIO) -> bool:
    """True if everything after the failed record is zero bytes (blocks allocated, never written)."""
    try:
        return not f.read().strip(b"\0")
    except OSError:
        return False


def _damaged(path: Path, f: BinaryIO, exc: Exception, started: bool) -> LogFormatError:
    try:
        where = f" near byte {f.tell()}"
    except (OSError, ValueError):
        where = ""
    what = "damaged" if started else "not a readable MCAP log"
    return LogFormatError(f"{path}: {what}{where} ({type(exc).__name__}: {exc})")
