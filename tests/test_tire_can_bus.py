"""Tire over CAN through python-can's virtual bus: fake -> bus -> TireCanDriver -> Recorder -> MCAP.

Also holds the checks the slcan and cross-process tests share: every delivered sample
recorded once, in order, with its value, its stamp within 1 ms of the truth, and the
loss counted exactly (the MCAP sequence is the sample index including lost samples, so a
miscount shifts every later sample onto the wrong truth and the value check fails).

Why 1 ms and not the pty test's 0.5 ms: these drives are 2-3 s long, so the clock model's
drift comes from 8-12 quarter-second buckets, and beside a CPU-bound process the receive
floor of a loaded 2-core machine can rise for a second: a 3200 Hz FD stream through the
slcan pty was once stamped 146 -> 564 µs off, a straight line over its 3 s (a drift error of
~140 ppm), in one of four loaded passes. Each check prints a ``MARGIN`` line
(``benchmarks/stress_realtime.sh`` summarises them).
"""

from __future__ import annotations

import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import Recorder
from sovkit.drivers.tire.adxl375 import G0, LSB_G
from sovkit.schemas.can_frame import FD_FRAME_SCHEMA, FRAME_SCHEMA, frame_codec
from sovkit.schemas.imu import ImuCodec
from sovkit.sim.fakes.can import UNKNOWN_ID, BusSink, CanFaults, FakeCanTire

STAMP_LIMIT_NS = 1_000_000


def can_rig(wheel: str = "fr", **device: Any) -> dict[str, Any]:
    """A one-device tire-can rig dict."""
    return {
        "rig": "can-test",
        "output": {"compression": "zstd", "flush_seconds": 0.5},
        "devices": {f"tire_{wheel}": {"kind": "tire-can", "wheel": wheel, **device}},
    }


def read_log(path: Path, wheel: str = "fr") -> dict[str, Any]:
    """Accel stamps/values/sequences, raw frames, attachments and metadata of a log."""
    reader = LogReader(path)
    accel, raw = [], []
    raw_schema = ""
    for channel, msg in reader.messages([f"/tire/{wheel}/accel", f"/tire/{wheel}/raw"]):
        if channel.topic.endswith("accel"):
            accel.append(msg)
        else:
            raw.append(msg)
            raw_schema = reader.contents.schema_name(channel.id)
    stamps, values = ImuCodec(f"tire_{wheel}").decode([m.data for m in accel])
    codec = frame_codec(f"tire_{wheel}", fd=raw_schema == FD_FRAME_SCHEMA)
    return {
        "stamps": stamps,
        "values": values,
        "seqs": np.array([m.sequence for m in accel], dtype=np.int64),
        "raw": [codec.decode(m.data) for m in raw],
        "raw_schema": raw_schema,
        "attachments": {a.name: a.data for a in reader.contents.attachments},
        "metadata": reader.contents.metadata,
    }


def check_against_truth(
    report: dict[str, Any], log: dict[str, Any], stats: dict[str, Any], anchors: tuple[int, int]
) -> int:
    """Assert the recording equals what the fake delivered; returns the number of samples checked."""
    delivered = np.array(report["delivered"], dtype=bool)
    true_ns = np.array(report["true_ns"], dtype=np.int64)
    counts = np.array(report["counts"], dtype=np.float64)
    seqs = log["seqs"]
    assert len(seqs) > 0, "nothing recorded"
    first = int(np.argmax(delivered))
    idx = first + seqs - seqs[0]
    assert np.all(np.diff(idx) > 0), "samples out of order or repeated"
    assert idx[-1] < len(delivered) and delivered[idx].all(), "a recorded sample maps onto one never delivered"
    last = int(idx[-1])
    assert len(idx) == int(delivered[first : last + 1].sum()), "every delivered sample recorded exactly once"
    assert stats["samples_lost"] == int((~delivered[first : last + 1]).sum()), "loss counted exactly"
    np.testing.assert_allclose(log["values"], counts[idx] * LSB_G * G0, rtol=1e-12, atol=0)
    # both sides on the monotonic clock (the fake may be another process with its own anchor)
    rec = log["stamps"] - anchors[0] + anchors[1]
    truth = true_ns[idx] - report["timebase_anchor_realtime_ns"] + report["timebase_anchor_monotonic_ns"]
    err = rec - truth
    worst, settled = np.abs(err).max() / 1e3, np.abs(err[truth - truth[0] > 1e9]).max(initial=0) / 1e3
    print(
        f"MARGIN {_margin_name()} max_us={worst:.0f}/{STAMP_LIMIT_NS // 1000} "
        f"after_1s_max_us={settled:.0f}/- median_us={np.median(np.abs(err)) / 1e3:.0f}/-"
    )
    assert np.abs(err).max() < STAMP_LIMIT_NS, (
        f"stamp error max {np.abs(err).max() / 1e3:.0f} µs, mean {err.mean() / 1e3:.0f} µs"
    )
    return len(idx)


def _margin_name() -> str:
    """``can_slcan[fd-3200Hz]`` from the running test's id."""
    test = os.environ.get("PYTEST_CURRENT_TEST", "can").split(" ")[0]
    module, _, rest = test.partition("::")
    short = Path(module).stem.removeprefix("test_").removeprefix("tire_")
    param = rest[rest.index("[") :] if "[" in rest else ""
    return f"{short}{param}"


def session_anchors(log: dict[str, Any]) -> tuple[int, int]:
    """(realtime, monotonic) anchors of the recording process."""
    s = log["metadata"]["sov_session"]
    return int(s["timebase_anchor_realtime_ns"]), int(s["timebase_anchor_monotonic_ns"])


class RecorderThread:
    """A Recorder running in a thread until :meth:`finish`."""

    def __init__(self, rig: dict[str, Any], out: Path) -> None:
        self.recorder = Recorder(parse_rig(rig), out)
        self.result: list[Any] = []
        self.thread = threading.Thread(target=lambda: self.result.append(self.recorder.run()), daemon=True)
        self.thread.start()
        deadline = time.monotonic() + 10
        driver = self.recorder.drivers[0]
        while getattr(driver, "link").bus is None:  # noqa: B009 - the driver type is not known statically
            assert time.monotonic() < deadline, "the recorder did not open the bus"
            assert self.thread.is_alive(), "the recorder stopped"
            time.sleep(0.01)

    def finish(self, tail: float = 1.4) -> dict[str, Any]:
        """Wait ``tail`` (the stamping hold), stop, return the driver's counters."""
        time.sleep(tail)
        self.recorder.request_stop("test")
        self.thread.join(20)
        assert self.result, "recorder did not finish"
        return dict(self.recorder.drivers[0].stats())


@pytest.mark.realtime
@pytest.mark.parametrize(
    ("fd", "rate", "counter_start"),
    [(False, 500.0, 65536 - 30_000), (True, 3200.0, (1 << 32) - 1_200_000)],
    ids=["classic-500Hz", "fd-3200Hz"],
)
def test_virtual_bus_every_sample_once_stamps_and_faults(
    tmp_path: Path, fd: bool, rate: float, counter_start: int
) -> None:
    channel = f"sov-{uuid.uuid4().hex[:8]}"
    out = tmp_path / "drive.mcap"
    rec = RecorderThread(can_rig(interface="virtual", channel=channel, fd=fd, rate=rate), out)
    layout = rec.recorder.drivers[0].protocol.layout  # type: ignore[attr-defined]
    faults = CanFaults(
        drop_every=41,
        bad_dlc_every=67,
        unknown_every=29,
        error_every=97,
        jitter_ms=2.0,
        drift_ppm=60.0,
        counter_start=counter_start,  # u16 / u32 counter wraps mid-drive
    )
    fake = FakeCanTire(BusSink("virtual", channel, fd=fd), layout, rate=rate, faults=faults, seed=3)
    report = fake.run(2.5)
    stats = rec.finish()
    log = read_log(out)

    n = check_against_truth(report.__dict__, log, stats, session_anchors(log))
    assert n > 0.85 * rate * 2.5
    assert stats["bad_dlc"] == len(report.frames_bad_dlc) > 0
    assert stats["unknown_id"] == report.unknown_frames > 0
    assert stats["error_frames"] == report.error_frames > 0
    assert stats["resets"] == 0 and stats["decode_errors"] == 0
    # every frame on the wire is in the log raw, exactly as sent
    sent = report.frames - len(report.frames_dropped) + report.unknown_frames + report.error_frames
    assert stats["frames"] == len(log["raw"]) == sent
    assert log["raw_schema"] == (FD_FRAME_SCHEMA if fd else FRAME_SCHEMA)
    bad = [f for f in log["raw"] if f.arbitration_id == layout.frame_id and f.dlc == fake.bad_length]
    assert len(bad) == len(report.frames_bad_dlc)
    assert all(f.data == bytes(range(8)) for f in log["raw"] if f.arbitration_id == UNKNOWN_ID and not f.is_error)
    assert sum(f.is_error for f in log["raw"]) == report.error_frames
    dbc = log["attachments"]["tire_fr/tire.dbc"]
    assert b"BO_ 885 TireAccel: 8" in dbc and b"BO_ 886 TireAccelFd: 64" in dbc


@pytest.mark.realtime
def test_bus_off_reopens_the_bus_and_counts_the_frames_missed(tmp_path: Path) -> None:
    channel = f"sov-{uuid.uuid4().hex[:8]}"
    out = tmp_path / "busoff.mcap"
    rec = RecorderThread(can_rig(interface="virtual", channel=channel, rate=500.0), out)
    layout = rec.recorder.drivers[0].protocol.layout  # type: ignore[attr-defined]
    fake = FakeCanTire(BusSink("virtual", channel), layout, rate=500.0, faults=CanFaults(bus_off_at=0.8), seed=1)
    report = fake.run(2.0)
    stats = rec.finish()
    log = read_log(out)
    assert stats["bus_off"] == 1 and stats["recoveries"] == 1 and stats["reconnects"] == 1
    # frames sent while the bus was being reopened reached nobody: the fake cannot know which,
    # but the counted loss must make every later sample land on its own truth
    seqs = log["seqs"]
    assert seqs[-1] - seqs[0] + 1 == len(seqs) + stats["samples_lost"]
    counts = np.array(report.counts, dtype=np.float64)
    np.testing.assert_allclose(log["values"], counts[seqs - seqs[0]] * LSB_G * G0, rtol=1e-12)
    assert len(seqs) > 0.8 * 1000
