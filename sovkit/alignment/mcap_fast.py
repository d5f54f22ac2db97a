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
    A sub-array dtype (``(3,)f8``) gives a view of shape [n, 3] of its base type, as numpy gives such a field.
    """
    dt = np.dtype(dtype)
    n = len(buf) - dt.itemsize + 1
    if n <= 0:
        return np.zeros(0, dtype=dt)
    if dt.subdtype is None:
        return np.ndarray((n,), dtype=dt, buffer=buf, strides=(1,))
    base, shape = dt.subdtype
    inner = np.zeros(shape, dtype=base).strides
    return np.ndarray((n, *shape), dtype=base, buffer=buf, strides=(1, *inner))


def _lengths(buf: npt.NDArray[np.uint8], offsets: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """The u64 record length after each message's opcode."""
    out: npt.NDArray[np.int64] = _bytewise(buf, "<u8")[offsets + 1].astype(np.int64)
    return out


def _sorted(offsets: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
    """``offsets`` in increasing order (an index lists them by log time: mostly they are already)."""
    if len(offsets) < 2 or bool((offsets[1:] >= offsets[:-1]).all()):
        return offsets
    return np.sort(offsets)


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


HUGE_BYTES = 4 << 20  # numpy asks the kernel for huge pages for arrays of this size or more


class _Column:
    """An array built by appends, each copied into spare room at its end.

    The parts are not kept and joined at the end: their memory is reused at once, and the copy is
    made while a part is still in the cache. Room is taken for the rows ``expect``ed (untouched room
    costs no memory), else grown in place by half. Room of at least HUGE_BYTES is backed by huge pages
    (numpy advises them from 4 MiB), which saves the kernel hundreds of page faults per column.
    """

    def __init__(self) -> None:
        self.data: np.ndarray | None = None
        self.n = 0

    def append(self, values: np.ndarray, expect: int = 0) -> None:
        """Copy ``values`` (rows of one dtype and shape, the first's) after the rows so far."""
        k = len(values)
        if self.data is None:
            row = values.dtype.itemsize * int(np.prod(values.shape[1:]))
            rows = max(k, expect, HUGE_BYTES // max(row, 1) + 1)  # room of 4 MiB or more: numpy asks for huge pages
            self.data = np.empty((rows, *values.shape[1:]), dtype=values.dtype)
        elif self.n + k > len(self.data):  # no view of data is handed out before array(): resize is safe
            self.data.resize((max(self.n + k, expect, len(self.data) * 3 // 2), *self.data.shape[1:]), refcheck=False)
        self.data[self.n : self.n + k] = values
        self.n += k

    def array(self, dtype: npt.DTypeLike = np.uint8) -> np.ndarray:
        """The rows appended (``dtype``, empty, if none); the column is done."""
        if self.data is None:
            return np.zeros(0, dtype=dtype)
        self.data.resize((self.n, *self.data.shape[1:]), refcheck=False)
        data, self.data = self.data, None
        return data


@dataclass
class _Parts:
    log: _Column = field(default_factory=_Column)  # int64
    pub: _Column = field(default_factory=_Column)  # int64
    seq: _Column = field(default_factory=_Column)  # uint32
    runs: list[bytes] = field(default_factory=list)  # fixed topics: contiguous message records
    columns: dict[str, _Column] = field(default_factory=dict)
    dtype: np.dtype[np.void] | None = None  # header + the asked payload fields, per record
    spans: list[tuple[int, np.dtype[np.void]]] = field(default_factory=list)  # of dtype's fields, for _gather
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
        self.done = 0.0  # share of the log's bytes walked (set by walk)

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

    def chunk(self, data: npt.NDArray[np.uint8], index: dict[int, npt.NDArray[np.int64]]) -> None:
        """The messages of the wanted channels in decompressed chunk records, found by the chunk's index.

        ``data`` may be a buffer the walker reuses: what is kept is copied out of it (fields by numpy
        gathers, payloads from one ``bytes`` copy of it, made only when a channel needs one).
        Where every channel of the chunk is known, only the wanted channels' index entries are read;
        the full walk (indexed messages, then a scan of the gaps between them) is needed only where
        the chunk may bring a channel or schema record that its own messages use, or has no index.
        """
        held: list[bytes] = []

        def records() -> bytes:
            if not held:
                held.append(data.tobytes())
            return held[0]

        if not index:
            self._scan(records(), 0, len(data))
            return
        if all(ch in self.channels for ch in index):
            for ch, entries in index.items():
                if ch in self.keep:
                    off = _sorted(entries)
                    if not self._gather(ch, data, off):
                        self._add(ch, records(), data, off)
            return
        offs = {ch: _sorted(off) for ch, off in index.items()}
        lengths = {ch: _lengths(data, off) for ch, off in offs.items()}  # read once, also for _add
        offsets = np.concatenate(list(offs.values()))
        order = np.argsort(offsets, kind="stable")
        offsets = offsets[order]
        ends = offsets + 9 + np.concatenate(list(lengths.values()))[order]
        # non-message records (schemas, channels) sit in the gaps between indexed messages
        starts = np.concatenate(([0], ends))
        stops = np.concatenate((offsets, [len(data)]))
        gap = stops > starts
        for a, b in zip(starts[gap].tolist(), stops[gap].tolist(), strict=True):
            self._scan(data[a:b].tobytes(), 0, b - a)  # a copy of the gap only (the records there are few)
        for ch, off in offs.items():
            if ch in self.keep and not self._gather(ch, data, off):
                self._add(ch, records(), data, off, lengths[ch])

    def _gather(self, ch: int, buf: npt.NDArray[np.uint8], off: npt.NDArray[np.int64]) -> bool:
        """Decode the asked fields of channel ``ch``'s messages at ``off`` straight from ``buf``.

        One fancy index per span of nearby fields (at the message offsets plus the span's offset in the
        record; the first span holds the record length), so no message bytes are joined; each field is
        then a view of its span's copy (the result joins them). False (nothing taken) where :meth:`_add`
        must do it: the channel has no asked fields, keeps only headers, or its messages are not all of
        the one size seen.
        """
        names = self.fields.get(self.keep.get(ch, ""))
        p = self.parts[ch]
        if names is None or ch in self.headers_only or p.blobs or not len(off):
            return False
        if p.dtype is None:  # the layout, from the first message
            length = int(_lengths(buf, off[:1])[0])
            schema = self.schemas.get(self.channels[ch].schema_id)
            sample = buf[off[0] + MSG_HEADER_SIZE : off[0] + 9 + length].tobytes()
            p.dtype = _columns_dtype(cdr_dtype(schema.name if schema else "", sample), names, 9 + length)
        if not p.spans:
            p.spans = _spans(p.dtype, ["length", "sequence", "log_time", "publish_time", *names])
        got: dict[str, np.ndarray] = {}
        for start, span in p.spans:
            arr = _bytewise(buf, f"V{span.itemsize}")[off + start].view(span)
            got.update((name, arr[name]) for name in span.names or ())
        if not np.all(got["length"] == p.dtype.itemsize - 9):
            return False
        p.sizes.add(p.dtype.itemsize - MSG_HEADER_SIZE)
        expect = _expected(p.log.n + len(off), self.done)
        p.log.append(got["log_time"].view(np.int64), expect)  # u8 -> i64 as astype would: the same bits
        p.pub.append(got["publish_time"].view(np.int64), expect)
        p.seq.append(got["sequence"].view(np.uint32), expect)
        for name in names:
            p.columns.setdefault(name, _Column()).append(got[name], expect)
        return True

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
            p.columns.setdefault(name, _Column()).append(arr[name])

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
                    p.log.array(np.int64),
                    p.pub.array(np.int64),
                    p.seq.array(np.uint32),
                    None,
                    None,
                    columns={k: v.array() for k, v in p.columns.items()},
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
                    p.log.array(np.int64),
                    p.pub.array(np.int64),
                    p.seq.array(np.uint32),
                    empty,
                    p.blobs if p.blobs else None,
                )
        return FastLog(topics, self.schemas, self.channels, self.metadata, truncated)


def _expected(rows: int, done: float) -> int:
    """A topic's rows at the end of the log, guessed from its ``rows`` in the ``done`` share of it (room for columns).

    A third over the even rate, at most 64 times the rows so far (a topic that starts late grows its room).
    """
    return min(int(rows / max(done, 1e-6) * 1.3), 64 * rows + 1024)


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


SPAN_GAP = 32  # fields at most this many bytes apart are gathered as one span


def _spans(record: np.dtype[np.void], names: Sequence[str]) -> list[tuple[int, np.dtype[np.void]]]:
    """The named fields of a record dtype as runs of nearby fields: (offset in the record, dtype of the run)."""
    fields: Mapping[str, Any] = record.fields or {}
    runs: list[list[tuple[str, np.dtype[Any], int]]] = []
    end = -SPAN_GAP - 1
    for name in sorted(names, key=lambda n: fields[n][1]):
        fmt, at = fields[name][0], fields[name][1]
        if at > end + SPAN_GAP:
            runs.append([])
        runs[-1].append((name, fmt, at))
        end = max(end, at + fmt.itemsize)
    spans = []
    for run in runs:
        start = run[0][2]
        stop = max(at + fmt.itemsize for _, fmt, at in run)
        dtype = np.dtype(
            {
                "names": [n for n, _, _ in run],
                "formats": [f for _, f, _ in run],
                "offsets": [at - start for _, _, at in run],
                "itemsize": stop - start,
            }
        )
        spans.append((start, dtype))
    return spans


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


GROUP_BYTES = 2 << 20  # consecutive indexed chunks are given to the reader together, up to this many bytes
Index = dict[int, npt.NDArray[np.int64]]  # message offsets per channel, in the records given to the reader
_RECORD = struct.Struct("<BQ")  # a record's opcode and length
_INDEX = struct.Struct("<BQHI")  # a MessageIndex record's opcode, length, channel, byte length of its entries


_MESSAGE_INDEX, _CHUNK = int(Opcode.MESSAGE_INDEX), int(Opcode.CHUNK)  # plain ints: the walk compares ~15 k records


class _Groups:
    """Decompresses chunks into one reused buffer and hands the reader consecutive indexed chunks together.

    A chunk holds whole records, so consecutive chunks side by side are a valid run of records; the
    reader's numpy work is then done once per group instead of once per chunk (chunks are ~160 kB, a
    few hundred messages), and no group is ever joined: each chunk is decompressed at its place.
    An unindexed chunk (a cut-off tail) is handed alone, after the group before it.
    """

    def __init__(self, reader: _Reader) -> None:
        self.reader = reader
        self.buf = np.empty(max(GROUP_BYTES, HUGE_BYTES), dtype=np.uint8)  # huge pages, as _Column
        self.fill = 0  # bytes of the group's chunks at the start of buf
        self.chunks = 0
        self.index: dict[int, list[npt.NDArray[np.int64]]] = {}  # per channel: its offsets in buf, chunk by chunk
        self.dctx = zstandard.ZstdDecompressor()

    def full(self, size: int) -> bool:
        """Whether the group is not empty and a chunk of ``size`` bytes more would pass GROUP_BYTES."""
        return self.chunks > 0 and self.fill + size > GROUP_BYTES

    def open(self, compression: str, data: memoryview, size: int) -> int:
        """Decompress a chunk after the group's chunks; returns its length (its records are not in the group yet)."""
        if compression == "zstd" and zstandard.frame_content_size(data) == size:
            out = self._room(size)
            reader = self.dctx.stream_reader(data, read_size=len(data))
            got = 0
            while got < size and (n := reader.readinto(out[got:])):
                got += n
            if got != size:
                raise LogFormatError(f"zstd chunk of {got} bytes, its record says {size}")
            return size
        records = _decompress(compression, data, size)
        self._room(len(records))[:] = np.frombuffer(records, dtype=np.uint8)
        return len(records)

    def _room(self, size: int) -> npt.NDArray[np.uint8]:
        """``size`` bytes of buf after the group (grown, the group kept, where it has no room)."""
        if self.fill + size > len(self.buf):
            grown = np.empty(self.fill + size, dtype=np.uint8)
            grown[: self.fill] = self.buf[: self.fill]
            self.buf = grown
        return self.buf[self.fill : self.fill + size]

    def add(self, size: int, index: Index | None) -> None:
        """The opened chunk is complete: into the group with its ``index`` (None: it has none: to the reader alone)."""
        if index is not None:
            for ch, off in index.items():
                self.index.setdefault(ch, []).append(off)
            self.fill += size
            self.chunks += 1
        else:
            at = self.fill
            self.flush()
            self.reader.chunk(self.buf[at : at + size], {})

    def flush(self) -> None:
        """Give the group to the reader (nothing if it is empty)."""
        if self.index:  # else the group has no message of a channel the reader keeps or does not know
            merged = {ch: v[0] if len(v) == 1 else np.concatenate(v) for ch, v in self.index.items()}
            self.reader.chunk(self.buf[: self.fill], merged)
        self.fill, self.index, self.chunks = 0, {}, 0


def _indexes(data: mmap.mmap, pos: int, reader: _Reader, base: int) -> tuple[int, Index | None]:
    """The MessageIndex records at ``pos`` (those after a chunk): where they end, and the offsets they give.

    Only the entries of channels the reader keeps or does not know yet are read, as offsets plus ``base``
    (the chunk's place in the group); None: no index at all.
    """
    index: Index = {}
    end = len(data)
    unpack, known, keep = _INDEX.unpack_from, reader.channels, reader.keep
    found = False
    while pos + 15 <= end:
        opcode, length, ch, n = unpack(data, pos)
        if opcode != _MESSAGE_INDEX or pos + 9 + length > end:
            break
        found = True
        if ch in keep or ch not in known:
            index[ch] = np.frombuffer(data[pos + 15 : pos + 15 + n], dtype="<i8")[1::2] + base
        pos += 9 + length
    return pos, index if found else None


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
        groups = _Groups(reader)
        while pos + 9 <= size:
            opcode, length = _RECORD.unpack_from(data, pos)
            body_at, pos_next = pos + 9, pos + 9 + length
            if pos_next > size:
                break  # cut inside this record
            if opcode == _CHUNK:
                reader.done = pos_next / size
                usize, clen = struct.unpack_from("<QxxxxI", data, body_at + 16)
                if groups.full(usize):
                    groups.flush()
                    yield True
                compression = bytes(data[body_at + 32 : body_at + 32 + clen]).decode()
                (dlen,) = struct.unpack_from("<Q", data, body_at + 32 + clen)
                start = body_at + 40 + clen
                records = groups.open(compression, view[start : start + dlen], usize)
                pos, index = _indexes(data, pos_next, reader, groups.fill)
                groups.add(records, index)
                continue
            if groups.chunks:
                groups.flush()  # before any record that follows it in the file
                yield True
            if opcode == Opcode.MESSAGE:
                reader._scan(bytes(data[pos:pos_next]), 0, pos_next - pos)
            elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA):
                reader.record(_parse(opcode, data[body_at:pos_next]))
            elif opcode in (Opcode.DATA_END, Opcode.FOOTER):
                truncated = False
                break
            pos = pos_next
        groups.flush()
    yield truncated
