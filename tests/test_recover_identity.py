"""`sov recover` pairs re-derived and logged samples by identity, and checks chunk CRCs (issue 30 item 10).

The logs are written through the project's own writer (:class:`LogWriter`) from the tire
protocol's records, as the recorder writes them, with real files; a crash is a log cut
without its footer, shedding is decoded records left out mid-drive.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from mcap.reader import make_reader

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.metadata import SESSION_METADATA, session_metadata
from sovkit.acquisition.recover import recover
from sovkit.acquisition.writer import LogWriter
from sovkit.drivers.tire.frame import encode_frame_v1
from sovkit.drivers.tire.serial import TireSerialProtocol
from sovkit.record import Record

RIG = {
    "rig": "recover-test",
    "devices": {"tire_fr": {"kind": "tire-serial", "port": "/dev/null", "wheel": "fr", "hold_seconds": 1.0}},
}
T0 = 1_700_000_000_000_000_000


def drive(seconds: float = 4.0, split_every: int = 0) -> tuple[TireSerialProtocol, list[Record]]:
    """500 Hz frames of 10 samples, read in chunks; ``split_every`` > 0 cuts chunks mid-frame."""
    rig = parse_rig(RIG)
    proto = TireSerialProtocol(rig.devices["tire_fr"])  # type: ignore[arg-type]
    rng = np.random.default_rng(5)
    stream = b""
    hosts = []
    for i in range(int(seconds * 50)):
        counts = rng.integers(-500, 500, size=(10, 3)).astype(np.int16)
        stream += encode_frame_v1(i & 0xFFFF, i * 20_000, 2000, counts)
        hosts.append((len(stream), T0 + i * 20_000_000 + 18_000_000 + int(rng.integers(0, 300_000))))
    records: list[Record] = []
    start = 0
    step = split_every or None
    ends = sorted({end for end, _ in hosts} | (set(range(step, len(stream), step)) if step else set()))
    for end in ends:
        host = next(h for e, h in hosts if e >= end)
        records.extend(proto.feed(stream[start:end], host))
        start = end
    return proto, records


def write_log(path: Path, records: list[Record], *, compression: str = "zstd", chunk_size: int = 1 << 20) -> None:
    """Session metadata, then the records, then a cut: no footer (the writer's file closed unfinished)."""
    rig = parse_rig(RIG)
    proto = TireSerialProtocol(rig.devices["tire_fr"])  # type: ignore[arg-type]
    w = LogWriter(path, compression=compression, chunk_size=chunk_size)
    w.add_metadata(SESSION_METADATA, session_metadata(rig, T0))
    for spec in proto.describe():
        w.register(spec)
    w.write_many(records)
    w.flush()
    w._file.close()  # a crash after the last flush: no summary, no footer


def accel_of(path: Path) -> list[tuple[int, int, bytes]]:
    with path.open("rb") as f:
        return [
            (m.log_time, m.sequence, m.data)
            for _, ch, m in make_reader(f).iter_messages(log_time_order=False)
            if ch.topic == "/tire/fr/accel"
        ]


def test_shed_records_are_restored_and_none_duplicated(tmp_path: Path) -> None:
    """k decoded records shed mid-drive: recover brings exactly those back, and every chunk split mid-frame."""
    proto, records = drive(split_every=37)
    held = proto.flush(T0 + 10**10)  # what the hold had when the recorder was killed
    accel = [r for r in records if r.topic == "/tire/fr/accel"]
    shed = accel[500:800]  # k = 300 samples the queue shed mid-drive
    kept = [r for r in records if r not in set(shed)]
    broken, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    write_log(broken, kept)
    report = recover([broken], fixed)
    got = accel_of(fixed)
    want = sorted((r.log_time, r.sequence, r.data) for r in [*accel, *held])
    assert len(got) == len({(t, s) for t, s, _ in got}), "duplicates"
    assert sorted(got) == want  # every sample once, byte for byte as the recorder made it
    assert report.rederived["/tire/fr/accel"] == len(shed) + len(held)
    assert report.mismatched == {} and report.compared["/tire/fr/accel"] == len(accel) - len(shed)


def test_a_zero_patched_uncompressed_chunk_is_reported_and_left_out(tmp_path: Path) -> None:
    _, records = drive(seconds=2.0)
    broken, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    write_log(broken, records, compression="none", chunk_size=8192)
    raw = bytearray(broken.read_bytes())
    with broken.open("rb") as f:
        chunks = _chunk_offsets(f)
    start, length = chunks[len(chunks) // 2]
    middle = start + length // 2
    raw[middle : middle + 64] = bytes(64)  # a disk block that came back as zeros
    broken.write_bytes(bytes(raw))
    report = recover([broken], fixed)
    assert len(report.corrupt_chunks) == 1, report.corrupt_chunks
    meta = _metadata(fixed)
    assert meta["corrupt_chunks"] == "1"
    with fixed.open("rb") as f:  # mcap's own reader, with its CRC checks
        raw = sum(ch.topic == "/tire/fr/raw" for _, ch, _ in make_reader(f, validate_crcs=True).iter_messages())
    assert 0 < raw < sum(r.topic == "/tire/fr/raw" for r in records)  # the corrupt chunk's are not copied


def _chunk_offsets(f: object) -> list[tuple[int, int]]:
    """(offset, length) of every chunk record, by walking the file's records."""
    import struct

    data = f.read()  # type: ignore[attr-defined]
    out, at = [], 8
    while at + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, at)
        if op == 0x06:  # Chunk
            out.append((at, 9 + n))
        at += 9 + n
    return out


def _metadata(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        for m in make_reader(f).iter_metadata():
            if m.name == "sov_recovery":
                return dict(m.metadata)
    raise AssertionError("no sov_recovery metadata")


def test_chunks_split_mid_frame_are_re_derived_exactly(tmp_path: Path) -> None:
    """Reads that end inside a frame (a loaded host) re-derive byte for byte: the raw decoder reads each frame_id.

    Before, the chunks were decoded with a codec built for an empty frame_id: 4 bytes of the
    length field in front of every chunk, which broke every frame a chunk boundary cut.
    """
    proto, records = drive(seconds=3.0, split_every=37)
    held = proto.flush(T0 + 10**10)
    accel = [r for r in records if r.topic == "/tire/fr/accel"]
    broken, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    write_log(broken, records)
    report = recover([broken], fixed)
    assert report.mismatched == {} and report.compared["/tire/fr/accel"] == len(accel)
    assert report.rederived["/tire/fr/accel"] == len(held)
    assert json.loads(_metadata(fixed)["mismatched"]) == {}
