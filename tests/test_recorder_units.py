"""The recorder's parts without devices: queue shedding, disk guard, split sessions, recovery, EFBIG."""

from __future__ import annotations

import io
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.guard import DiskGuard
from sovkit.acquisition.queue import RECORD_OVERHEAD, RecordQueue
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import Recorder
from sovkit.acquisition.recover import recover, unfinished_logs
from sovkit.acquisition.session import SessionWriter, manifest_path, resolve_parts
from sovkit.record import Record, TopicSpec, records_of
from sovkit.schemas.raw import SCHEMA as RAW_SCHEMA
from sovkit.schemas.raw import RawChunkCodec
from sovkit.schemas.registry import decoder
from sovkit.tools.keys import KeyLabels
from sovkit.tools.status import StatusView
from tests.conftest import tire_rig

CAM, IMU, RAW = "/camera/front/image/compressed", "/tire/fr/accel", "/tire/fr/raw"


def rec(topic: str, t: int, size: int) -> Record:
    return Record(topic, t, t, b"x" * size, t)


def test_queue_sheds_camera_first_then_decoded_never_raw() -> None:
    cost = 1000 + RECORD_OVERHEAD
    q = RecordQueue(max_bytes=10 * cost)
    for i in range(6):  # one frame per batch, as the camera driver emits them (shedding is per batch)
        q.put([rec(CAM, i, 1000)])
    for i in range(4):
        q.put([rec(IMU, 100 + i, 1000)])
    assert q.drops() == {} and q.bytes == 10 * cost
    q.put([rec(IMU, 200, 1000)])  # evicts the oldest camera frame
    q.put([rec(CAM, 300, 1000)])  # does not fit: dropped
    assert q.drops() == {CAM: 2}
    q.put([rec(RAW, 400 + i, 1000) for i in range(12)])  # evicts every camera frame, then decoded ones
    assert q.drops() == {CAM: 7, IMU: 5}
    taken = q.take_some(0.0, 1 << 30)
    assert [r.topic for r in taken] == [RAW] * 12  # raw kept, past the bound
    assert sum(q.drops().values()) + len(taken) == 6 + 4 + 1 + 1 + 12


def test_disk_guard_warns_then_stops_before_the_floor() -> None:
    free = [10_000_000_000]
    guard = DiskGuard(lambda: free[0], min_free_bytes=2_000_000_000, warn_minutes=10, chunk_size=1 << 20)
    rate = 10_000_000  # 10 MB/s
    states = []
    for s in range(900):
        written = s * rate
        free[0] = 10_000_000_000 - written
        st = guard.check(s * 1_000_000_000, written, 0)
        states.append(st)
        if st.stop:
            break
    first_warn = next(i for i, st in enumerate(states) if st.warning)
    assert states[first_warn].minutes_left is not None and states[first_warn].minutes_left < 10
    # stopped at the first check with less than 3 s of writing (+ chunk, summary) left above the floor
    assert states[-1].stop and free[0] - 2_000_000_000 > 2 * rate
    assert not any(st.stop for st in states[:-1])


def test_session_parts_are_cut_by_log_time_and_self_contained(tmp_path: Path) -> None:
    out = tmp_path / "drive.mcap"
    codec = RawChunkCodec("tire_fr")

    def on_open(w: object, t: int) -> None:
        w.add_metadata("sov_session", {"rig": "t"})  # type: ignore[attr-defined]
        w.add_attachment("rig.yaml", "application/yaml", b"rig: t\n", t)  # type: ignore[attr-defined]

    s = SessionWriter(out, 0, split_seconds=1.0, grace_ns=300_000_000, on_open=on_open)
    s.register(TopicSpec(RAW, RAW_SCHEMA))
    for i in range(300):  # 3 s at 100 Hz; every record written 200 ms late, as held samples are
        t = i * 10_000_000
        s.write_many([Record(RAW, t - 200_000_000, t - 200_000_000, codec.encode(t, b"ab"), i)] if i >= 20 else [])
        s.tick(t)
    s.finish()
    parts = resolve_parts(manifest_path(out))
    assert [p.name for p in parts] == ["drive_0000.mcap", "drive_0001.mcap", "drive_0002.mcap"]
    manifest = json.loads(manifest_path(out).read_text())
    assert manifest["finished"] and manifest["late_records"] == 0
    total = 0
    for part, entry in zip(parts, manifest["parts"], strict=True):
        r = LogReader(part)
        times = [m.log_time for _, m in r.messages()]
        assert r.contents.has_footer and "sov_session" in r.contents.metadata
        assert [a.name for a in r.contents.attachments] == ["rig.yaml"]
        assert all(entry["cut_start_ns"] <= t for t in times)
        assert entry["cut_end_ns"] is None or all(t < entry["cut_end_ns"] for t in times)
        total += len(times)
    assert total == 280


def _truncated_log(tmp_path: Path) -> tuple[Path, int]:
    path = tmp_path / "broken.mcap"
    codec = RawChunkCodec("tire_fr")
    s = SessionWriter(path, 0, flush_seconds=0.1)
    s.register(TopicSpec(RAW, RAW_SCHEMA))
    for i in range(100):
        s.write_many([Record(RAW, i * 10_000_000, i * 10_000_000, codec.encode(i, b"abc"), i)])
        s.tick(i * 10_000_000)
    s.finish()
    size = path.stat().st_size
    path.write_bytes(path.read_bytes()[: size * 2 // 3])
    return path, 100


def test_recover_rebuilds_an_indexed_file_and_never_touches_the_broken_one(tmp_path: Path) -> None:
    broken, _ = _truncated_log(tmp_path)
    before = broken.read_bytes()
    assert unfinished_logs(tmp_path) == [broken]
    kept = [m.sequence for _, m in LogReader(broken).messages()]
    report = recover([broken], tmp_path / "fixed.mcap")
    assert broken.read_bytes() == before
    fixed = LogReader(tmp_path / "fixed.mcap")
    assert [m.sequence for _, m in fixed.messages()] == kept and len(kept) > 30
    assert fixed.contents.has_footer and report.truncated[0] and report.messages[RAW] == len(kept)
    assert unfinished_logs(tmp_path) == [broken]
    with pytest.raises(Exception, match="exists already"):
        recover([broken], tmp_path / "fixed.mcap")


EFBIG_CHILD = """
import resource, sys
from sovkit.acquisition.session import SessionWriter
from sovkit.acquisition.writer import WriteError
from sovkit.record import Record, TopicSpec
resource.setrlimit(resource.RLIMIT_FSIZE, (200_000, 200_000))
s = SessionWriter(sys.argv[1], 0, flush_seconds=0.1)
s.register(TopicSpec("/tire/fr/raw", "sov_msgs/msg/RawChunk"))
try:
    for i in range(100_000):
        s.write_many([Record("/tire/fr/raw", i * 1_000_000, i * 1_000_000, bytes(range(256)) * 4, i)])
        s.tick(i * 1_000_000)
except WriteError as exc:
    print(exc)
    s.abort()
    sys.exit(4)
"""


def test_file_size_limit_leaves_a_readable_prefix_and_one_line(tmp_path: Path) -> None:
    out = tmp_path / "big.mcap"
    p = subprocess.run([sys.executable, "-c", EFBIG_CHILD, str(out)], capture_output=True, text=True, check=False)
    assert p.returncode == 4, p.stderr
    assert len(p.stdout.strip().splitlines()) == 1 and "File too large" in p.stdout and not p.stderr
    reader = LogReader(out)
    n = sum(1 for _ in reader.messages())
    assert n > 50 and not reader.contents.has_footer
    assert out.stat().st_size <= 200_000
    report = recover([out], tmp_path / "fixed.mcap")
    assert report.bytes_lost == 0 and report.messages["/tire/fr/raw"] == n  # cut back to the last whole chunk


def test_a_label_after_the_end_of_the_drive_is_refused_not_silently_lost(tmp_path: Path) -> None:
    rig = parse_rig({"rig": "t", "devices": {"g": {"kind": "nmea-serial", "port": "loop://"}}})
    notes: list[str] = []
    recorder = Recorder(rig, tmp_path / "a.mcap", drivers=[])
    keys = KeyLabels(recorder, rig.labels.road_types, notes.append)
    recorder.run(0.05)
    keys.handle("3")  # a key pressed while `sov record` prints its summary
    assert recorder.set_label(text="late") is None
    assert notes == ["label: road brick not recorded: the drive has ended"]
    labels = [m for ch, m in LogReader(tmp_path / "a.mcap").messages() if ch.topic == "/sov/labels"]
    assert len(labels) == 1  # the start label only


@pytest.mark.realtime
def test_disk_guard_through_the_recorder_warns_then_finishes_above_the_floor(fake_tire: Any, tmp_path: Path) -> None:
    """A fake disk 16 MB above the floor that another writer fills at 3 MB/s besides the log.

    The guard must take the disk's rate (not only the log's ~50 kB/s) to keep 3 s of
    writing in reserve: checked once a second, it stops with at least 2 s (6 MB) left, and
    finishing the log takes well under that (measured ~0.2 s on the busy 2-core machine).
    """
    fake_tire("--rate", "500")
    out = tmp_path / "a.mcap"
    floor, other_bps = 100_000_000, 3_000_000
    t_first: list[float] = []

    def free() -> int:
        now = time.monotonic()
        t_first[:] = t_first or [now]
        used = out.stat().st_size if out.exists() else 0
        return floor + 16_000_000 - used - int(other_bps * (now - t_first[0]))

    rig = tire_rig(tmp_path / "tire_fr", 500)
    rig["output"].update(min_free_bytes=floor, warn_minutes=10.0)
    terminal = io.StringIO()
    view = StatusView(parse_rig(rig), stream=terminal, live=False)
    recorder = Recorder(parse_rig(rig), out, free_space=free)
    result = recorder.run(30.0, on_tick=view.update)
    left = free() - floor
    assert result.stopped_by == "disk guard" and result.exit_code == 3 and result.seconds < 10
    assert result.summary is not None and "ended early by the disk guard" in result.summary.reasons
    assert left > 0, f"crossed the floor by {-left} bytes"
    reader = LogReader(out)
    rows = []
    for ch, m in reader.messages():
        if ch.topic == "/diagnostics":
            st = next(
                s for s in decoder("diagnostic_msgs/msg/DiagnosticArray")(m.data).status if s.name == "sov: recorder"
            )
            rows.append((st.level, st.message, int({v.key: v.value for v in st.values}["disk_free_bytes"])))
    assert reader.contents.has_footer and "sov_session_summary" in reader.contents.metadata
    warned = [r for r in rows if r[0] == 1 and "floor in" in r[1]]
    assert warned and all(f > floor for *_, f in rows)
    stop_free = next(f for level, msg, f in rows if level == 1 and "reached: finishing" in msg)
    print(f"MARGIN disk_guard stop_headroom_mb={(stop_free - floor) / 1e6:.1f}/6 end_headroom_mb={left / 1e6:.1f}/0")
    assert stop_free - floor >= 2 * other_bps, (stop_free - floor, left)
    assert "WARNING disk:" in terminal.getvalue() and "floor in" in terminal.getvalue()


def test_records_of_equals_one_record_per_sample() -> None:
    made = records_of("/tire/fr/accel", 7, [1, 2, 3], [b"a", b"bb", b"c"], [10, 11, 12])
    assert made == [Record("/tire/fr/accel", 7, p, d, s) for p, d, s in ((1, b"a", 10), (2, b"bb", 11), (3, b"c", 12))]
    assert all(type(r) is Record for r in made) and made[1].data == b"bb" and made[2].sequence == 12


def test_a_mixed_batch_keeps_each_topics_order_and_takes_raw_first() -> None:
    q = RecordQueue(1 << 20)
    batch = [Record(t, i, i, b"x", i) for i, t in enumerate(["/tire/fr/accel", "/tire/fr/raw"] * 3)]
    q.put(batch)
    taken = q.take_some(0.0, 1 << 20)
    assert [r.topic for r in taken] == ["/tire/fr/raw"] * 3 + ["/tire/fr/accel"] * 3
    assert [r.sequence for r in taken] == [1, 3, 5, 0, 2, 4]
    assert q.accepted == {"/tire/fr/raw": 3, "/tire/fr/accel": 3}


def test_the_control_loop_sleeps_to_what_is_due_and_at_most_its_bound() -> None:
    from sovkit.acquisition.recorder import CONTROL_WAKE_S, _idle_s

    s = 1_000_000_000
    assert _idle_s(0, 5 * s, None) == CONTROL_WAKE_S  # nothing due soon: the bound
    assert _idle_s(0, s // 25, None) == pytest.approx(0.04)  # the next diagnostics
    assert _idle_s(0, 5 * s, s // 50) == pytest.approx(0.02)  # the end of a timed drive
    assert _idle_s(2 * s, s, None) == 0.0  # overdue: no sleep
