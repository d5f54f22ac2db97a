"""Read chosen topics of an MCAP log into numpy arrays, fast, also when the log is truncated.

The generic readers build a Python object per message (~30 000 Imu/s here). This reader
walks the file's top-level records (a few per chunk), decompresses each chunk once and
uses the chunk's MessageIndex records to find every message of the wanted channels; the
fixed 31-byte message headers and fixed-size payloads are then gathered with numpy fancy
indexing, so a topic of fixed-layout messages costs a few array operations per chunk.
Records that the indexes do not cover (schemas, channels inside chunks) are parsed with
mcap's own record classes, and a chunk without indexes (cut-off tail) is scanned record by
record. Cross-checked against mcap's reader in the tests.
"""

from __future__ import annotations

import io
import mmap
import struct
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from fnmatch import fnmatchcase
from pathlib import Path
from typing import Any

import lz4.frame
import numpy as np
import numpy.typing as npt
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Metadata, Schema

from sovkit.errors import LogFormatError
from sovkit.schemas.cdr_layout import cdr_dtype
from sovkit.schemas.mcap_layout import MAGIC, MSG_HEADER, MSG_HEADER_SIZE


def _bytewise(buf: npt.NDArray[np.uint8], dtype: npt.DTypeLike) -> np.ndarray:
    """A view of ``buf`` whose element i is the ``dtype`` value starting at byte i (no copy).

    Gathering a field of many records at their byte offsets is then one fancy index (the
    reads are unaligned, which numpy handles), instead of gathering bytes and viewing them.
    """
    dt = np.dtype(dtype)
    n = len(buf) - dt.itemsize + 1
    if n <= 0:
        return np.zeros(0, dtype=dt)
    return np.ndarray((n,), dtype=dt, buffer=buf, strides=(1,))


def _lengths(buf: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The u64 record length after each message's opcode."""
    out: npt.NDArray[np.int64] = _bytewise(buf, "<u8")[offsets + 1].astype(np.int64)
    return out


@dataclass
class TopicArrays:
    """Every message of one topic, in file order."""

    topic: str
    schema_name: str
    log_time: npt.NDArray[np.int64]
    publish_time: npt.NDArray[np.int64]
    sequence: npt.NDArray[np.uint32]
    fixed: npt.NDArray[np.uint8] | None  # [n, size] when all payloads have one size (a view)
    blobs: list[bytes] | None  # otherwise
    records: np.ndarray | None = None  # fixed topics: the whole message records, header + payload
    columns: dict[str, np.ndarray] = field(default_factory=dict)  # decoded fields asked for

    def __len__(self) -> int:
        return len(self.log_time)

    def view(self, payload: np.dtype[np.void]) -> np.ndarray:
        """The payloads of a fixed topic as a structured array of ``payload`` (no copy)."""
        if self.records is None or self.fixed is None:
            raise LogFormatError(f"{self.topic}: messages do not have one fixed size")
        n, size = self.fixed.shape
        if payload.itemsize > size:
            raise LogFormatError(f"{self.topic}: layout of {payload.itemsize} bytes, messages have {size}")
        fields: Mapping[str, Any] = payload.fields or {}
        shifted = np.dtype(
            {
                "names": list(fields),
                "formats": [fields[k][0] for k in fields],
                "offsets": [fields[k][1] + MSG_HEADER_SIZE for k in fields],
                "itemsize": self.records.dtype.itemsize,
            }
        )
        return np.ndarray(
            (n,), dtype=shifted, buffer=self.records.base if self.records.base is not None else self.records
        )

    def payloads(self) -> list[bytes]:
        """Each payload as bytes."""
        if self.blobs is not None:
            return self.blobs
        assert self.fixed is not None
        return [row.tobytes() for row in self.fixed]


@dataclass
class _Parts:
    log: list[npt.NDArray[np.int64]] = field(default_factory=list)
    pub: list[npt.NDArray[np.int64]] = field(default_factory=list)
    seq: list[npt.NDArray[np.uint32]] = field(default_factory=list)
    runs: list[bytes] = field(default_factory=list)  # fixed topics: contiguous message records
    columns: dict[str, list[np.ndarray]] = field(default_factory=dict)
    dtype: np.dtype[np.void] | None = None  # header + the asked payload fields, per record
    count: int = 0
    blobs: list[bytes] = field(default_factory=list)
    sizes: set[int] = field(default_factory=set)


@dataclass
class FastLog:
    """Result of :func:`read_topics`."""

    topics: dict[str, TopicArrays]
    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    metadata: dict[str, dict[str, str]]
    truncated: bool


def _cat(parts: list[Any], dtype: Any) -> Any:
    return np.concatenate(parts) if parts else np.zeros(0, dtype=dtype)


def _decompress(compression: str, data: bytes | memoryview, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        return bytes(zstandard.ZstdDecompressor().decompress(data, max_output_size=size))
    if compression == "lz4":
        return bytes(lz4.frame.decompress(data))
    raise LogFormatError(f"unsupported chunk compression {compression!r}")


def _parse(opcode: int, body: bytes) -> Schema | Channel | Metadata | None:
    stream = ReadDataStream(io.BytesIO(body))
    readers: dict[int, Any] = {Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel, Opcode.METADATA: Metadata}
    cls = readers.get(opcode)
    return None if cls is None else cls.read(stream)  # type: ignore[no-any-return]


class _Reader:
    def __init__(
        self, topics: set[str] | None, fields: Mapping[str, Sequence[str]], payload_topics: set[str] | None = None
    ) -> None:
        self.wanted = topics
        self.patterns = [t for t in topics or () if "*" in t]
        self.fields = fields
        self.payload_topics = payload_topics
        self.headers_only: set[int] = set()  # channels of which only the message headers are kept
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.keep: dict[int, str] = {}
        self.parts: dict[int, _Parts] = {}

    def record(self, rec: Schema | Channel | Metadata | None) -> None:
        if isinstance(rec, Schema):
            self.schemas[rec.id] = rec
        elif isinstance(rec, Channel):
            self.channels[rec.id] = rec
            if self.wanted is None or rec.topic in self.wanted or any(fnmatchcase(rec.topic, w) for w in self.patterns):
                self.keep[rec.id] = rec.topic
                self.parts.setdefault(rec.id, _Parts())
                p = self.payload_topics
                if p is not None and rec.topic not in p and not any(fnmatchcase(rec.topic, w) for w in p):
                    self.headers_only.add(rec.id)
        elif isinstance(rec, Metadata):
            self.metadata[rec.name] = dict(rec.metadata)

    def chunk(self, records: bytes, index: dict[int, npt.NDArray[np.uint64]]) -> None:
        """The messages of the wanted channels in decompressed chunk records, found by the chunk's index.

        Where every channel of the chunk is known, only the wanted channels' index entries are read;
        the full walk (indexed messages, then a scan of the gaps between them) is needed only where
        the chunk may bring a channel or schema record that its own messages use, or has no index.
        """
        if not index:
            self._scan(records, 0, len(records))
            return
        buf = np.frombuffer(records, dtype=np.uint8)
        if all(ch in self.channels for ch in index):
            for ch, entries in index.items():
                if ch in self.keep:
                    self._add(ch, records, buf, np.sort(entries.astype(np.int64)))
            return
        offs = {ch: np.sort(off.astype(np.int64)) for ch, off in index.items()}
        lengths = {ch: _lengths(buf, off) for ch, off in offs.items()}  # read once, also for _add
        offsets = np.concatenate(list(offs.values()))
        order = np.argsort(offsets, kind="stable")
        offsets = offsets[order]
        ends = offsets + 9 + np.concatenate(list(lengths.values()))[order]
        # non-message records (schemas, channels) sit in the gaps between indexed messages
        starts = np.concatenate(([0], ends))
        stops = np.concatenate((offsets, [len(records)]))
        gap = stops > starts
        for a, b in zip(starts[gap].tolist(), stops[gap].tolist(), strict=True):
            self._scan(records, a, b)
        for ch, off in offs.items():
            if ch in self.keep:
                self._add(ch, records, buf, off, lengths[ch])

    def _add(
        self,
        ch: int,
        records: bytes,
        buf: npt.NDArray[np.uint8],
        off: npt.NDArray[np.int64],
        lengths: npt.NDArray[np.int64] | None = None,
    ) -> None:
        """Take the messages of channel ``ch`` at ``off`` (sorted), of record ``lengths`` if known."""
        p = self.parts[ch]
        if ch in self.headers_only:
            self._headers(p, buf, off)
            return
        if lengths is None:
            lengths = _lengths(buf, off)
        length = int(lengths[0]) if len(lengths) else 0
        size = length - (MSG_HEADER_SIZE - 9)
        if p.blobs or not np.all(lengths == length) or (p.sizes and size not in p.sizes):
            if p.runs:  # the topic turned out variable: convert what we have
                self._runs_to_blobs(p)
            self._headers(p, buf, off)
            sizes = lengths - (MSG_HEADER_SIZE - 9)
            start = off + MSG_HEADER_SIZE
            p.blobs.extend(records[a : a + n] for a, n in zip(start.tolist(), sizes.tolist(), strict=True))
            return
        # one size: byte runs of consecutive messages (one slice per run, not per message)
        p.sizes.add(size)
        rec = 9 + length
        breaks = np.flatnonzero(np.diff(off) != rec) + 1
        bounds = np.concatenate(([0], breaks, [len(off)]))
        starts = off[bounds[:-1]].tolist()
        stops = (off[bounds[1:] - 1] + rec).tolist()
        names = self.fields.get(self.keep[ch])
        if names is None:
            p.runs.extend(records[a:b] for a, b in zip(starts, stops, strict=True))
            p.count += len(off)
            return
        # decode the asked fields per chunk: only they are kept (cache-sized copies)
        if p.dtype is None:
            schema = self.schemas.get(self.channels[ch].schema_id)
            sample = records[starts[0] + MSG_HEADER_SIZE : starts[0] + rec]
            p.dtype = _columns_dtype(cdr_dtype(schema.name if schema else "", sample), names, rec)
        # one join of the runs and strided field copies beat gathering each field at its offsets
        arr = np.frombuffer(b"".join([records[a:b] for a, b in zip(starts, stops, strict=True)]), dtype=p.dtype)
        p.log.append(arr["log_time"].astype(np.int64))
        p.pub.append(arr["publish_time"].astype(np.int64))
        p.seq.append(arr["sequence"].astype(np.uint32))
        for name in names:
            p.columns.setdefault(name, []).append(arr[name].copy())

    @staticmethod
    def _headers(p: _Parts, buf: npt.NDArray[np.uint8], off: npt.NDArray[np.int64]) -> None:
        """Log time, publish time and sequence of the messages at ``off`` (the fixed 31-byte header)."""
        header: Mapping[str, Any] = MSG_HEADER.fields or {}
        for name, out in (("log_time", p.log), ("publish_time", p.pub), ("sequence", p.seq)):
            fmt, at = header[name][0], header[name][1]
            out.append(_bytewise(buf, fmt)[off + at].astype(np.uint32 if name == "sequence" else np.int64))

    @staticmethod
    def _runs_to_blobs(p: _Parts) -> None:
        size = next(iter(p.sizes)) + MSG_HEADER_SIZE
        arr = np.frombuffer(b"".join(p.runs), dtype=_record_dtype(size - MSG_HEADER_SIZE))
        p.log.append(arr["log_time"].astype(np.int64))
        p.pub.append(arr["publish_time"].astype(np.int64))
        p.seq.append(arr["sequence"].astype(np.uint32))
        p.blobs.extend(row.tobytes() for row in arr["payload"])
        p.runs.clear()
        p.count = 0

    def _scan(self, records: bytes, pos: int, end: int) -> None:
        """Record-by-record walk of a region (gaps, or a chunk with no index)."""
        msgs: list[int] = []
        while pos + 9 <= end:
            opcode = records[pos]
            (length,) = struct.unpack_from("<Q", records, pos + 1)
            if pos + 9 + length > end:
                break
            if opcode == Opcode.MESSAGE:
                msgs.append(pos)
            else:
                self.record(_parse(opcode, records[pos + 9 : pos + 9 + length]))
            pos += 9 + length
        if msgs:
            off = np.array(msgs, dtype=np.int64)
            buf = np.frombuffer(records, dtype=np.uint8)
            channels = buf[(off + 9)[:, None] + np.arange(2)].view("<u2").ravel()
            for ch in np.unique(channels).tolist():
                if ch in self.keep:
                    self._add(ch, records, buf, off[channels == ch])

    def result(self, truncated: bool) -> FastLog:
        topics = {}
        for ch, p in self.parts.items():
            topic = self.keep[ch]
            schema = self.schemas.get(self.channels[ch].schema_id)
            name = schema.name if schema else ""
            if p.runs and p.blobs:
                self._runs_to_blobs(p)
            if p.columns:
                topics[topic] = TopicArrays(
                    topic,
                    name,
                    _cat(p.log, np.int64),
                    _cat(p.pub, np.int64),
                    _cat(p.seq, np.uint32),
                    None,
                    None,
                    columns={k: np.concatenate(v) for k, v in p.columns.items()},
                )
            elif p.runs:
                size = next(iter(p.sizes))
                records = np.frombuffer(b"".join(p.runs), dtype=_record_dtype(size))
                fixed = np.lib.stride_tricks.as_strided(
                    np.frombuffer(records.data, dtype=np.uint8, offset=MSG_HEADER_SIZE),
                    shape=(len(records), size),
                    strides=(records.dtype.itemsize, 1),
                    writeable=False,
                )
                topics[topic] = TopicArrays(
                    topic,
                    name,
                    records["log_time"].astype(np.int64),
                    records["publish_time"].astype(np.int64),
                    records["sequence"].astype(np.uint32),
                    fixed,
                    None,
                    records,
                )
            else:
                empty = None if p.blobs or ch in self.headers_only else np.zeros((0, 0), dtype=np.uint8)
                topics[topic] = TopicArrays(
                    topic,
                    name,
                    _cat(p.log, np.int64),
                    _cat(p.pub, np.int64),
                    _cat(p.seq, np.uint32),
                    empty,
                    p.blobs if p.blobs else None,
                )
        return FastLog(topics, self.schemas, self.channels, self.metadata, truncated)


def _columns_dtype(payload: np.dtype[np.void], names: Sequence[str], record_size: int) -> np.dtype[np.void]:
    """Header fields plus the named payload fields, at their offsets in a whole record."""
    header: Mapping[str, Any] = MSG_HEADER.fields or {}
    fields: Mapping[str, Any] = payload.fields or {}
    missing = [n for n in names if n not in fields]
    if missing:
        raise LogFormatError(f"no field {missing[0]!r} in the message layout")
    return np.dtype(
        {
            "names": [*header, *names],
            "formats": [header[k][0] for k in header] + [fields[n][0] for n in names],
            "offsets": [header[k][1] for k in header] + [fields[n][1] + MSG_HEADER_SIZE for n in names],
            "itemsize": record_size,
        }
    )


def _record_dtype(size: int) -> np.dtype[np.void]:
    """A whole message record: the 31-byte header and ``size`` payload bytes."""
    return np.dtype([*MSG_HEADER.descr, ("payload", f"V{size}")] if size else MSG_HEADER.descr)


def read_topics(
    path: str | Path,
    topics: Iterable[str] | None = None,
    *,
    fields: Mapping[str, Sequence[str]] | None = None,
    payload_topics: Iterable[str] | None = None,
) -> FastLog:
    """Messages of ``topics`` (default all; ``*`` patterns allowed) as arrays, in file order.

    ``fields`` names, per fixed-layout topic, the payload fields to decode (dotted names as
    in :func:`sovkit.schemas.cdr_layout.cdr_dtype`); those topics then carry ``columns``
    instead of their raw payloads, which is much lighter on memory. ``payload_topics`` (default
    all; patterns allowed) limits the topics whose payloads are kept: the others carry only
    their times and sequence numbers (``fixed`` and ``blobs`` None), as `sov info` needs.
    """
    reader = _Reader(
        None if topics is None else set(topics),
        dict(fields or {}),
        None if payload_topics is None else set(payload_topics),
    )
    *_, truncated = walk(Path(path), reader)
    return reader.result(truncated)


GROUP_BYTES = 8 << 20  # consecutive indexed chunks are given to the reader together, up to this many bytes
NOT_WANTED = np.zeros(0, dtype=np.uint64)  # the index entry of a known channel the reader does not keep
ChunkData = tuple[bytes, dict[int, npt.NDArray[np.uint64]]]  # decompressed records, message offsets per channel


def _merge(group: list[ChunkData]) -> ChunkData:
    """Consecutive decompressed chunks as one: their records joined, their message offsets shifted.

    A chunk holds whole records, so the join is a valid run of records; the reader's numpy work
    is then done once per group instead of once per chunk (chunks are ~160 kB, a few hundred messages).
    """
    if len(group) == 1:
        return group[0]
    index: dict[int, list[npt.NDArray[np.uint64]]] = {}
    base = 0
    for records, idx in group:
        for ch, off in idx.items():
            index.setdefault(ch, []).append(off if off is NOT_WANTED else off + np.uint64(base))
        base += len(records)
    merged = {ch: v[0] if v[0] is NOT_WANTED else np.concatenate(v) for ch, v in index.items()}
    return b"".join(r for r, _ in group), merged


class _Groups:
    """Hands a reader its chunks in file order: consecutive indexed chunks merged, an unindexed chunk alone."""

    def __init__(self, reader: _Reader) -> None:
        self.reader = reader
        self.chunks: list[ChunkData] = []
        self.bytes = 0

    def add(self, chunk: ChunkData) -> None:
        """A complete chunk: into the group, or (without an index) to the reader after the group."""
        if chunk[1]:
            self.chunks.append(chunk)
            self.bytes += len(chunk[0])
        else:
            self.flush()
            self.reader.chunk(*chunk)

    def flush(self) -> None:
        """Give the group to the reader (nothing if it is empty)."""
        if self.chunks:
            self.reader.chunk(*_merge(self.chunks))
            self.chunks, self.bytes = [], 0


def walk(path: Path, reader: _Reader) -> Iterator[bool]:
    """Feed the log's records to ``reader``; yields after each group of chunks, finally whether the log was cut."""
    with path.open("rb") as f:
        try:
            data = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
        except ValueError as exc:
            raise LogFormatError(f"{path}: empty file, not an MCAP log") from exc
    with data, memoryview(data) as view:  # chunks are decompressed straight from the map (no copy)
        if data[:8] != MAGIC:
            raise LogFormatError(f"{path}: not an MCAP log (bad magic)")
        pos, size = 8, len(data)
        truncated = True
        pending: ChunkData | None = None
        groups = _Groups(reader)
        while pos + 9 <= size:
            opcode = data[pos]
            (length,) = struct.unpack_from("<Q", data, pos + 1)
            body_at, pos_next = pos + 9, pos + 9 + length
            if pos_next > size:
                break  # cut inside this record
            if opcode == Opcode.MESSAGE_INDEX and pending is not None:
                (ch, n) = struct.unpack_from("<HI", data, body_at)
                if ch in reader.channels and ch not in reader.keep:
                    pending[1][ch] = NOT_WANTED  # a known channel the reader skips: its entries are not read
                else:
                    pairs = np.frombuffer(data[body_at + 6 : body_at + 6 + n], dtype="<u8").reshape(-1, 2)
                    pending[1][ch] = pairs[:, 1]
            else:
                if pending is not None:  # the open chunk is complete
                    groups.add(pending)
                    pending = None
                if groups.chunks and (opcode != Opcode.CHUNK or groups.bytes >= GROUP_BYTES):
                    groups.flush()  # before any record that follows it in the file
                    yield True
                if opcode == Opcode.CHUNK:
                    usize, clen = struct.unpack_from("<QxxxxI", data, body_at + 16)
                    compression = bytes(data[body_at + 32 : body_at + 32 + clen]).decode()
                    (dlen,) = struct.unpack_from("<Q", data, body_at + 32 + clen)
                    start = body_at + 40 + clen
                    pending = (_decompress(compression, view[start : start + dlen], usize), {})
                elif opcode == Opcode.MESSAGE:
                    reader._scan(bytes(data[pos:pos_next]), 0, pos_next - pos)
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                    reader.record(_parse(opcode, data[body_at:pos_next]))
                elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                    truncated = False
                    break
            pos = pos_next
        if pending is not None:
            groups.add(pending)
        groups.flush()
    yield truncated
