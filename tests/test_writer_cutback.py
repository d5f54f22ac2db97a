"""Counts after a disk-full cut-back (issue 30 item 11), on a real 8 MiB tmpfs.

After ENOSPC the writer cuts the file back to its last fsync, which drops the chunks it
finalised (by size) since then: the per-topic counts and the manifest must say what the
file holds, and what was cut is reported so it can be counted as lost.
"""

from __future__ import annotations

import contextlib
import json
from collections.abc import Callable
from pathlib import Path

from mcap.exceptions import EndOfFile
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from sovkit.acquisition.session import SessionWriter, manifest_path
from sovkit.acquisition.writer import LogWriter, WriteError
from sovkit.record import Record, TopicSpec
from sovkit.schemas.raw import SCHEMA as RAW_SCHEMA
from sovkit.schemas.raw import RawChunkCodec
from tests.test_cli import fill_disk, small_fs  # noqa: F401 - the fixture

SPECS = [TopicSpec("/tire/fr/raw", RAW_SCHEMA), TopicSpec("/gnss/raw", RAW_SCHEMA)]
T0 = 1_700_000_000_000_000_000


def batch(i0: int, n: int) -> list[Record]:
    codec = RawChunkCodec("x")
    out = []
    for i in range(i0, i0 + n):
        topic = SPECS[i % 3 == 0].topic
        out.append(Record(topic, T0 + i * 1000, T0 + i * 1000, codec.encode(T0 + i, bytes(range(200))), i))
    return out


def counts_in(path: Path) -> dict[str, int]:
    """Messages per topic, read with mcap's own stream reader up to where the file ends."""
    topics: dict[int, str] = {}
    out: dict[str, int] = {}
    with path.open("rb") as f, contextlib.suppress(EndOfFile):  # a log without a footer ends so
        for rec in StreamReader(f, validate_crcs=True).records:
            if isinstance(rec, Channel):
                topics[rec.id] = rec.topic
            elif isinstance(rec, Message):
                out[topics[rec.channel_id]] = out.get(topics[rec.channel_id], 0) + 1
    return out


def fill_until_it_fails(write: Callable[[list[Record]], None], start: int) -> int:
    """Write batches of 50 until ENOSPC; the index of the failing batch's first record."""
    i = start
    while i < start + 200_000:
        try:
            write(batch(i, 50))
        except WriteError as exc:
            if "No space left" not in str(exc):
                raise
            return i
        i += 50
    raise AssertionError("the full disk never failed a write")


def test_counts_after_a_cut_back_are_what_the_file_holds(small_fs: Path) -> None:  # noqa: F811
    out = small_fs / "drive.mcap"
    w = LogWriter(out, compression="none", chunk_size=8192)
    for spec in SPECS:
        w.register(spec)
    w.write_many(batch(0, 500))
    w.flush()  # the last fsync
    w.write_many(batch(500, 1500))  # ~40 chunks finalised by size, written, not fsynced
    assert out.stat().st_size > w.flushed_offset + 100_000
    fill_disk(small_fs / "filler")
    end = fill_until_it_fails(w.write_many, 2000)
    w.finish()
    held = counts_in(out)
    assert sum(held.values()) == 500
    assert w.topic_counts == held, (w.topic_counts, held)
    assert w.messages == 500
    # what was cut back is reported: every record handed over since the fsync, with the part of
    # the failing batch (from ``end``) that reached the writer
    assert end <= sum(w.cut_back.values()) + sum(held.values()) < end + 50


def test_manifest_after_a_cut_back_is_what_the_part_holds(small_fs: Path) -> None:  # noqa: F811
    out = small_fs / "drive.mcap"
    s = SessionWriter(out, T0, compression="none", chunk_size=8192, split_seconds=3600.0)
    for spec in SPECS:
        s.register(spec)
    s.write_many(batch(0, 500))
    s.current.writer.flush()
    s.write_many(batch(500, 1500))
    fill_disk(small_fs / "filler")
    fill_until_it_fails(s.write_many, 2000)
    (small_fs / "filler").unlink()  # room for the manifest
    s.abort()
    part = s.parts[0]
    held = counts_in(part.writer.path)
    entry = json.loads(manifest_path(out).read_text())["parts"][0]
    assert entry["topics"] == held and entry["messages"] == sum(held.values()) == 500
    assert s.topic_counts() == held
