"""A chunked MCAP writer with a batch message path, byte-identical to ``mcap``'s own ``Writer``.

mcap's ``Writer.add_message`` builds a Message object and a message-index tuple and makes
five ``struct.pack`` calls into a BytesIO for every message (~7 µs per Imu here). This
writer takes a whole batch: the 31-byte message headers are one numpy structured array,
runs of equal-size payloads (a frame of Imu samples) are laid out as one 2-D array, and a
chunk's MessageIndex records are built from arrays when the chunk closes. Everything else
(header, schemas, channels, metadata, attachments, chunk indexes, statistics, summary,
footer) is written with mcap's own record classes, in mcap's order and with its chunking
rule (a chunk closes after the message that takes it past ``chunk_size``), so a file is
byte for byte what ``mcap.writer.Writer`` writes for the same calls (tested).
"""

from __future__ import annotations

import itertools
import struct
import zlib
from array import array
from bisect import bisect_right
from collections import Counter
from collections.abc import Iterator, Sequence
from itertools import accumulate, chain, repeat
from operator import add
from typing import IO

import lz4.frame
import numpy as np
import numpy.typing as npt
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from sovkit.schemas.mcap_layout import MAGIC, MSG_HEADER, MSG_HEADER_SIZE

MSG_FIXED = MSG_HEADER_SIZE - 9  # message record length without its payload
MSG_PACK = struct.Struct("<BQHIQQ")  # the same header, packed one at a time
INDEX_HEAD = struct.Struct("<BQHI")  # MessageIndex: opcode, length, channel, entries length
CHUNK_HEAD = struct.Struct("<BQQQQI")  # Chunk: opcode, length, start, end, uncompressed size, crc
MIN_RUN = 8  # equal-size payloads laid out as a 2-D array from this many on
VECTOR_FROM = 256  # batches this large take the numpy path
COMPRESSIONS = ("zstd", "lz4", "")


def record_bytes(record: McapRecord) -> bytes:
    """One record, serialised by mcap's own record class."""
    b = RecordBuilder()
    record.write(b)
    return b.end()  # type: ignore[no-any-return,no-untyped-call]


def first_seen(values: npt.NDArray[np.uint16]) -> tuple[list[int], list[int]]:
    """The distinct values in order of first appearance, and how often each occurs."""
    u, first, counts = np.unique(values, return_index=True, return_counts=True)
    order = np.argsort(first, kind="stable")
    return u[order].tolist(), counts[order].tolist()


class PackedChunkIndexes:
    """Chunk indexes as their encoded records, in one buffer (~230 B a chunk, not a ~620 B object).

    Iterating gives one item whose ``write(builder)`` writes every index, as the summary
    section needs them: the file is byte-identical to writing the objects one by one.
    """

    def __init__(self) -> None:
        self._data = bytearray()
        self._count = 0

    def append(self, index: ChunkIndex) -> None:
        self._data += record_bytes(index)
        self._count += 1

    def __len__(self) -> int:
        return self._count

    def __iter__(self) -> Iterator[PackedChunkIndexes]:
        if self._count:
            yield self

    def write(self, builder: RecordBuilder) -> None:
        builder.write(self._data)

    @property
    def nbytes(self) -> int:
        return len(self._data)


class ChunkedWriter:
    """mcap's Writer API (``start``, ``register_*``, ``add_message``, ``flush``, ``finish``) plus ``add_messages``."""

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1 << 20, compression: str = "zstd") -> None:
        if compression not in COMPRESSIONS:
            raise ValueError(f"compression {compression!r}: allowed zstd, lz4 or '' (none)")
        self._stream = stream
        self._chunk_size = chunk_size
        self._compression = compression
        self._zstd = zstandard.ZstdCompressor()  # zstandard.compress's level, its context kept between chunks
        self._schemas: dict[int, Schema] = {}
        self._channels: dict[int, Channel] = {}
        self._chunk_indexes = PackedChunkIndexes()  # a long drive: thousands of chunks, kept encoded
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._stats = Statistics(
            attachment_count=0,
            channel_count=0,
            channel_message_counts={},
            chunk_count=0,
            message_count=0,
            metadata_count=0,
            message_start_time=0,
            message_end_time=0,
            schema_count=0,
        )
        self.added = 0  # messages of the last add_messages call taken before it returned or raised
        self.batch_counts: Counter[int] = Counter()  # messages by channel of the last add_messages call
        self._reset_chunk()

    def _reset_chunk(self) -> None:
        self._parts: list[bytes] = []  # the open chunk's records, uncompressed
        self._count = 0  # their bytes
        self._n = 0  # their messages
        self._start = self._end = 0
        # per message: channel, log time, offset in the chunk (the MessageIndex), as C arrays
        self._ich = array("H")
        self._it = array("Q")
        self._io = array("Q")

    # records outside the message path -------------------------------------------------------

    def start(self, profile: str = "", library: str = "") -> None:
        """The magic and the Header record."""
        self._stream.write(MAGIC + record_bytes(Header(profile=profile, library=library)))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        """A Schema record in the open chunk; returns its id."""
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas[schema.id] = schema
        self._stats.schema_count += 1
        self._add_to_chunk(record_bytes(schema))
        return schema.id

    def register_channel(
        self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        """A Channel record in the open chunk; returns its id."""
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            metadata=dict(metadata or {}),
            schema_id=schema_id,
        )
        self._channels[channel.id] = channel
        self._stats.channel_count += 1
        self._add_to_chunk(record_bytes(channel))
        return channel.id

    def _add_to_chunk(self, data: bytes) -> None:
        self._parts.append(data)
        self._count += len(data)
        if self._count > self._chunk_size:
            self._finalize()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """A Metadata record, written now (outside the open chunk) and indexed."""
        rec = record_bytes(Metadata(name=name, metadata=data))
        offset = self._stream.tell()
        self._stream.write(rec)
        self._stats.metadata_count += 1
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=len(rec), name=name))

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        """An Attachment record, written now (outside the open chunk) and indexed."""
        rec = record_bytes(
            Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data)
        )
        offset = self._stream.tell()
        self._stream.write(rec)
        self._stats.attachment_count += 1
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=offset,
                length=len(rec),
                create_time=create_time,
                log_time=log_time,
                data_size=len(data),
                name=name,
                media_type=media_type,
            )
        )

    # messages ---------------------------------------------------------------------------------

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """One message (mcap's signature)."""
        self.add_messages([channel_id], [log_time], [publish_time], [sequence], [data])

    def add_messages(
        self,
        channel_ids: Sequence[int],
        log_times: Sequence[int],
        publish_times: Sequence[int],
        sequences: Sequence[int],
        datas: Sequence[bytes],
    ) -> None:
        """Messages in order; chunks close by size exactly where mcap's writer would close them.

        A batch of ``VECTOR_FROM`` messages or more is laid out with numpy, a smaller one
        with one ``struct.pack`` per message (numpy's per-call cost would dominate). On an
        I/O error ``added`` says how many of them were taken (as mcap's writer counts: the
        one whose chunk failed to write is not).
        """
        n = len(datas)
        self.added = 0
        if not n:
            return
        st = self._stats
        t0, t1 = min(log_times), max(log_times)
        st.message_start_time = t0 if st.message_count == 0 else min(st.message_start_time, t0)
        st.message_end_time = max(st.message_end_time, t1)
        st.message_count += n
        counts = st.channel_message_counts
        self.batch_counts = Counter(channel_ids)
        for ch, k in self.batch_counts.items():  # in order of first appearance, as mcap counts
            counts[ch] = counts.get(ch, 0) + k
        if n < VECTOR_FROM:
            self._add_each(channel_ids, log_times, publish_times, sequences, datas, span=(t0, t1))
        else:
            self._add_vector(channel_ids, log_times, publish_times, sequences, datas)

    def _add_each(
        self,
        channel_ids: Sequence[int],
        log_times: Sequence[int],
        publish_times: Sequence[int],
        sequences: Sequence[int],
        datas: Sequence[bytes],
        *,
        span: tuple[int, int],
    ) -> None:
        """A small batch with C-level passes (``map``, ``accumulate``): no Python code per message.

        ``span`` is the batch's (earliest, latest) log time.
        """
        n = len(datas)
        sizes = list(map(len, datas))
        a = 0
        while a < n:
            # offsets of the messages in the open chunk, then where it ends after each of them
            ends = list(accumulate(map(add, sizes[a:] if a else sizes, repeat(MSG_HEADER_SIZE)), initial=self._count))
            # the first message that takes the open chunk past chunk_size closes it (after it); a
            # chunk already past it with schemas and channels alone closes after its first message
            b = min(a + max(1, bisect_right(ends, self._chunk_size)), n)
            whole = a == 0 and b == n  # the common case: no copies of the batch
            chans = channel_ids if whole else channel_ids[a:b]
            times = log_times if whole else log_times[a:b]
            data = datas if whole else datas[a:b]
            heads = map(
                MSG_PACK.pack,
                repeat(Opcode.MESSAGE),
                map(add, sizes if whole else sizes[a:b], repeat(MSG_FIXED)),
                chans,
                sequences if whole else sequences[a:b],
                times,
                publish_times if whole else publish_times[a:b],
            )
            self._parts += chain.from_iterable(zip(heads, data, strict=True))
            self._ich.extend(chans)
            self._it.extend(times)
            self._io.extend(ends[: b - a])
            t0, t1 = span if whole else (min(times), max(times))
            self._start = t0 if self._n == 0 else min(self._start, t0)
            self._end = t1 if self._n == 0 else max(self._end, t1)
            self._count = ends[b - a]
            self._n += b - a
            if self._count > self._chunk_size:
                self.added = b - 1
                self._finalize()
            a = self.added = b

    def _add_vector(
        self,
        channel_ids: Sequence[int],
        log_times: Sequence[int],
        publish_times: Sequence[int],
        sequences: Sequence[int],
        datas: Sequence[bytes],
    ) -> None:
        n = len(datas)
        lens = np.fromiter(map(len, datas), dtype=np.int64, count=n)
        head = np.empty(n, MSG_HEADER)
        head["opcode"] = Opcode.MESSAGE
        head["length"] = lens + MSG_FIXED
        head["channel"] = channel_ids
        head["sequence"] = sequences
        head["log_time"] = log_times
        head["publish_time"] = publish_times
        sizes = lens + MSG_HEADER_SIZE
        ends = np.cumsum(sizes)
        a = 0
        while a < n:
            base = int(ends[a - 1]) if a else 0
            # the first message that takes the open chunk past chunk_size closes it
            b = a + int(np.searchsorted(ends[a:], self._chunk_size - self._count + base, side="right")) + 1
            b = min(b, n)
            self._ich.extend(channel_ids[a:b])
            self._it.extend(log_times[a:b])
            self._io.extend((self._count + (ends[a:b] - base) - sizes[a:b]).tolist())
            self._parts.append(self._layout(head[a:b], datas[a:b], lens[a:b]))
            times = log_times[a:b]
            t0, t1 = min(times), max(times)
            self._start = t0 if self._n == 0 else min(self._start, t0)
            self._end = max(self._end, t1)
            self._count += int(ends[b - 1]) - base
            self._n += b - a
            if self._count > self._chunk_size:
                self.added = b - 1
                self._finalize()
            a = self.added = b

    @staticmethod
    def _layout(head: npt.NDArray[np.void], datas: Sequence[bytes], lens: npt.NDArray[np.int64]) -> bytes:
        """Message records: each header followed by its payload."""
        n = len(head)
        raw = head.view(np.uint8).reshape(n, MSG_HEADER_SIZE)
        cuts = [0, *(np.flatnonzero(np.diff(lens)) + 1).tolist(), n]
        pieces: list[bytes] = []
        for a, b in itertools.pairwise(cuts):
            size = int(lens[a])
            if b - a >= MIN_RUN and size:  # equal sizes: one 2-D array
                rows = np.empty((b - a, MSG_HEADER_SIZE + size), np.uint8)
                rows[:, :MSG_HEADER_SIZE] = raw[a:b]
                rows[:, MSG_HEADER_SIZE:] = np.frombuffer(b"".join(datas[a:b]), np.uint8).reshape(b - a, size)
                pieces.append(rows.tobytes())
            else:
                hb = raw[a:b].tobytes()
                for i, d in enumerate(datas[a:b]):
                    pieces.append(hb[i * MSG_HEADER_SIZE : (i + 1) * MSG_HEADER_SIZE])
                    pieces.append(d)
        return b"".join(pieces)

    def _finalize(self) -> None:
        """Close the open chunk: the Chunk record, then its MessageIndex records."""
        if self._n == 0:
            return  # schemas/channels alone stay for the next chunk, as in mcap's writer
        self._stats.chunk_count += 1
        data = b"".join(self._parts)
        if self._compression == "zstd":
            compressed = self._zstd.compress(data)
        elif self._compression == "lz4":
            compressed = lz4.frame.compress(data)
        else:
            compressed = data
        # the Chunk record as mcap's Chunk.write lays it out, its header packed here so that
        # the compressed records are written as they are (no copy into a record buffer)
        name = self._compression.encode()
        head = CHUNK_HEAD.pack(
            Opcode.CHUNK,
            CHUNK_HEAD.size - 9 + 4 + len(name) + 8 + len(compressed),
            self._start,
            self._end,
            len(data),
            zlib.crc32(data),
        )
        head += struct.pack(f"<I{len(name)}sQ", len(name), name, len(compressed))
        stream = self._stream
        chunk_start = stream.tell()
        stream.write(head)
        stream.write(compressed)
        chunk_length = len(head) + len(compressed)
        channels = np.frombuffer(self._ich, dtype=np.uint16)
        times = np.frombuffer(self._it, dtype=np.uint64)
        offsets = np.frombuffer(self._io, dtype=np.uint64)
        index_start = chunk_start + chunk_length
        index_offsets: dict[int, int] = {}
        pieces: list[bytes] = []
        at = index_start
        for ch, k in zip(*first_seen(channels), strict=True):
            mine = channels == ch
            pairs = np.empty((k, 2), "<u8")
            pairs[:, 0] = times[mine]
            pairs[:, 1] = offsets[mine]
            index_offsets[ch] = at
            pieces.append(INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 6 + 16 * k, ch, 16 * k) + pairs.tobytes())
            at += INDEX_HEAD.size + 16 * k
        stream.write(b"".join(pieces))
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._start,
                message_end_time=self._end,
                chunk_start_offset=chunk_start,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=at - index_start,
                compression=self._compression,
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        self._reset_chunk()

    # end --------------------------------------------------------------------------------------

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and flush the stream (no fsync)."""
        self._finalize()
        self._stream.flush()

    def finish(self) -> None:
        """The last chunk, DataEnd, the summary section (as mcap writes it), Footer and magic."""
        self._finalize()
        stream = self._stream
        stream.write(record_bytes(DataEnd(data_section_crc=0)))
        summary_start = stream.tell()
        groups: list[tuple[Opcode, Sequence[McapRecord | PackedChunkIndexes]]] = [
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(self._channels.values())),
            (Opcode.STATISTICS, [self._stats]),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),  # one item that writes them all
            (Opcode.ATTACHMENT_INDEX, list(self._attachment_indexes)),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        summary = RecordBuilder()
        offsets: list[SummaryOffset] = []
        for opcode, records in groups:
            start = summary.count
            for r in records:
                r.write(summary)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode, group_start=summary_start + start, group_length=summary.count - start
                )
            )
        offset_start = summary_start + summary.count
        for o in offsets:
            o.write(summary)
        data: bytes = summary.end()  # type: ignore[no-untyped-call]
        crc = zlib.crc32(data)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start if data else 0, offset_start), crc)
        stream.write(data)
        footer = Footer(summary_start=summary_start if data else 0, summary_offset_start=offset_start, summary_crc=crc)
        stream.write(record_bytes(footer) + MAGIC)
