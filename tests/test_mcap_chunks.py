"""The batch MCAP writer is byte-for-byte mcap's own Writer (issue 33 item 1).

Both writers get the same calls: schemas and channels registered between messages,
metadata and attachments while a chunk is open, explicit flushes, batches from one message
to more than a chunk, on both of its paths (one ``struct.pack`` per message, numpy), mixed
payload sizes and chunk sizes from one byte (a chunk per message) to the default.
"""

from __future__ import annotations

import io
import random

import pytest
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from sovkit.acquisition.mcap_chunks import VECTOR_FROM, ChunkedWriter

COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "": CompressionType.NONE}


def both(compression: str, chunk_size: int, seed: int, rounds: int, sizes: list[int]) -> tuple[bytes, bytes]:
    rng = random.Random(seed)
    a, b = io.BytesIO(), io.BytesIO()
    ref = McapWriter(a, chunk_size=chunk_size, compression=COMPRESSION[compression])
    new = ChunkedWriter(b, chunk_size=chunk_size, compression=compression)
    writers = (ref, new)
    for w in writers:
        w.start("ros2", "sovkit test")
    schema = [w.register_schema("sensor_msgs/msg/Imu", "ros2msg", b"float64 x\n" * 20) for w in writers]
    for w, s in zip(writers, schema, strict=True):
        w.register_channel("/tire/fr/raw", "cdr", s)
        w.register_channel("/tire/fr/accel", "cdr", s, {"k": "v"})
    channels = [1, 2, 2, 2]
    t = 1_700_000_000_000_000_000
    for k in range(rounds):
        if k == 6:
            for w in writers:
                w.add_metadata("session", {"rig": "test"})
                w.add_attachment(5, 6, "rig.yaml", "application/yaml", b"rig: test\n")
        if k == 10:  # a topic that appears mid-drive
            for w in writers:
                w.register_channel("/diagnostics", "cdr", w.register_schema("x/msg/Y", "ros2msg", b"int8 a"))
            channels.append(3)
        if k % 7 == 3:
            for w in writers:
                w.flush()
        n = rng.choice(sizes)
        ch, lt, pt, sq, ds = [], [], [], [], []
        for _ in range(n):
            c = rng.choice(channels)
            t += rng.randrange(-1000, 100_000)  # log times need not be monotone
            ch.append(c)
            lt.append(t)
            pt.append(t - rng.randrange(0, 10**6))
            sq.append(rng.randrange(0, 1 << 32))
            ds.append(rng.randbytes(332 if c == 2 else rng.randrange(0, 600)))
        for c, lt_, pt_, sq_, d in zip(ch, lt, pt, sq, ds, strict=True):
            ref.add_message(c, lt_, d, pt_, sq_)
        new.add_messages(ch, lt, pt, sq, ds)
    for w in writers:
        w.finish()
    return a.getvalue(), b.getvalue()


ALL = [0, 1, 33, VECTOR_FROM - 1, VECTOR_FROM, 700]


@pytest.mark.parametrize(
    ("compression", "chunk_size", "rounds", "sizes"),
    [("zstd", 1 << 20, 24, ALL), ("lz4", 5000, 24, ALL), ("", 1, 12, [0, 1, 33, VECTOR_FROM])],  # 1: chunk/message
)
def test_batch_writer_is_byte_identical_to_mcap(
    compression: str, chunk_size: int, rounds: int, sizes: list[int]
) -> None:
    ref, new = both(compression, chunk_size, 7, rounds, sizes)
    assert len(ref) > 50_000
    assert new == ref
