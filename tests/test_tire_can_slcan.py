"""Tire over CAN through a fake slcan (Lawicel) adapter on a pty, read by python-can's own slcan bus.

`sov fake tire --slcan-link PATH` runs in its own process, like a USB-CAN adapter; the
recorder opens PATH with ``interface: slcan`` exactly as it would open /dev/ttyACM0.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sovkit.schemas.can_frame import FD_FRAME_SCHEMA, FRAME_SCHEMA
from tests.conftest import FakeProcess
from tests.test_tire_can_bus import RecorderThread, can_rig, check_against_truth, read_log, session_anchors

SLCAN_OPTIONS = {"sleep_after_open": 0.05}  # python-can waits 2 s by default for boards that reset on open


@pytest.fixture
def fake_adapter(tmp_path: Path) -> Iterator[Any]:
    """Factory: `sov fake tire --slcan-link` with extra args; killed at teardown."""
    procs: list[FakeProcess] = []

    def start(*extra: str) -> FakeProcess:
        link, report = tmp_path / "ttyACM_can", tmp_path / "fake.json"
        p = FakeProcess(["fake", "tire", "--slcan-link", str(link), "--report", str(report), *extra], link, report)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.kill()


@pytest.mark.realtime
@pytest.mark.parametrize(("fd", "rate"), [(False, 500.0), (True, 3200.0)], ids=["classic-500Hz", "fd-3200Hz"])
def test_slcan_pty_every_sample_once_stamps_and_faults(
    fake_adapter: Any, tmp_path: Path, fd: bool, rate: float
) -> None:
    args = [
        "--rate",
        str(rate),
        "--seconds",
        "3",
        "--jitter-ms",
        "2",
        "--drop-every",
        "31",
        "--bad-dlc-every",
        "59",
        "--unknown-every",
        "23",
        "--drift-ppm",
        "-40",
    ]
    fake = fake_adapter(*args, *(["--fd", "--counter-start-us", str((1 << 32) - 1_500_000)] if fd else []))
    out = tmp_path / "slcan.mcap"
    rec = RecorderThread(
        can_rig(interface="slcan", channel=str(fake.link), fd=fd, rate=rate, options=SLCAN_OPTIONS), out
    )
    report = fake.wait()
    stats = rec.finish()
    log = read_log(out)

    n = check_against_truth(report, log, stats, session_anchors(log))
    assert n > 0.7 * rate * 3
    assert stats["bad_dlc"] == len(report["frames_bad_dlc"]) > 0
    assert stats["unknown_id"] == report["unknown_frames"] > 0
    assert stats["resets"] == 0 and stats["decode_errors"] == 0 and stats["recv_errors"] == 0
    assert log["raw_schema"] == (FD_FRAME_SCHEMA if fd else FRAME_SCHEMA)
    assert len(log["raw"]) == stats["frames"]
    if fd:
        tire = [f for f in log["raw"] if f.arbitration_id == 0x376]
        assert tire and all(f.is_fd and f.brs and len(f.data) == f.dlc for f in tire)
        assert sum(f.dlc == 48 for f in tire) == len(report["frames_bad_dlc"])  # the short ones, kept raw


@pytest.mark.realtime
def test_adapter_unplugged_and_replugged_reconnects_and_counts_the_gap(fake_adapter: Any, tmp_path: Path) -> None:
    fake = fake_adapter(
        "--rate",
        "500",
        "--seconds",
        "3.2",
        "--jitter-ms",
        "1",
        "--unplug-at",
        "1.3",
        "--unplug-for",
        "0.8",
        "--drop-every",
        "50",
    )
    out = tmp_path / "unplug.mcap"
    rig = can_rig(interface="slcan", channel=str(fake.link), rate=500.0, bitrate=250000, options=SLCAN_OPTIONS)
    rec = RecorderThread(rig, out)
    report = fake.wait()
    stats = rec.finish()
    log = read_log(out)

    check_against_truth(report, log, stats, session_anchors(log))
    assert stats["reconnects"] == 1 and stats["disconnects"] >= 1  # (+1 when the fake ends first)
    # python-can's slcan bus configured the adapter twice (start, reconnect): close, 250 kbit/s, open
    assert [c for c in report["host_commands"] if c in ("C", "S5", "O")][:3] == ["C", "S5", "O"]
    assert report["host_commands"].count("S5") == 2
    assert len(report["frames_undelivered"]) > 0.6 * 500 * 0.8  # the unplug really cost frames
    gap = np.diff(log["seqs"]).max()
    assert gap > 0.6 * 500 * 0.8  # ... and they show as a sequence gap in the log
