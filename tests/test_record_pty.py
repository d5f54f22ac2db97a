"""End to end through a real pty: `sov fake tire` -> TireSerialDriver -> Recorder -> MCAP."""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import Recorder
from sovkit.drivers.tire.adxl375 import G0, LSB_G
from sovkit.schemas.imu import ImuCodec
from sovkit.tools.info import log_info
from tests.conftest import tire_rig


def record_until_fake_ends(fake: Any, rig: dict[str, Any], out: Path, tail: float = 1.6) -> tuple[dict, Recorder]:
    recorder = Recorder(parse_rig(rig), out)
    result: list[Any] = []
    thread = threading.Thread(target=lambda: result.append(recorder.run()))
    thread.start()
    report = fake.wait()
    time.sleep(tail)  # let the last frames out of the 1 s stamping hold
    recorder.request_stop("test")
    thread.join(20)
    assert result, "recorder did not finish"
    return report, recorder


def read_accel(path: Path) -> tuple[np.ndarray, np.ndarray, list[int], dict[str, str]]:
    reader = LogReader(path)
    msgs = [m for _, m in reader.messages(["/tire/fr/accel"])]
    stamps, values = ImuCodec("tire_fr").decode([m.data for m in msgs])
    return stamps, values, [m.sequence for m in msgs], reader.contents.metadata["sov_session"]


def to_monotonic(ns: np.ndarray, anchor_real: int, anchor_mono: int) -> np.ndarray:
    return ns - anchor_real + anchor_mono


def test_3200hz_every_sample_in_order_and_stamps_within_half_a_millisecond(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire(
        "--rate",
        "3200",
        "--seconds",
        "8",  # 4 s left the drift estimate (checked below) within only ~2 sigma of its +-40 ppm
        "--jitter-ms",
        "4",
        "--drift-ppm",
        "100",
        "--counter-start-us",
        str((1 << 32) - 2_000_000),
    )  # the u32 counter wraps mid-drive
    out = tmp_path / "drive.mcap"
    report, recorder = record_until_fake_ends(fake, tire_rig(fake.link, 3200), out)
    delivered = np.array(report["delivered"])
    assert delivered.sum() >= 0.9 * 3200 * 3.5
    sent_counts = np.array(report["counts"])[delivered]
    true_ns = np.array(report["true_ns"], dtype=np.int64)[delivered]

    stamps, values, seqs, session = read_accel(out)
    assert len(stamps) == len(sent_counts), "every delivered sample recorded exactly once"
    np.testing.assert_allclose(values, sent_counts * LSB_G * G0, rtol=1e-12)
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    rec = to_monotonic(
        stamps, int(session["timebase_anchor_realtime_ns"]), int(session["timebase_anchor_monotonic_ns"])
    )
    truth = to_monotonic(true_ns, report["timebase_anchor_realtime_ns"], report["timebase_anchor_monotonic_ns"])
    err = rec - truth
    # the receive times themselves are off by up to the injected 4 ms jitter + frame span
    assert np.abs(err).max() < 500_000, f"max stamp error {np.abs(err).max() / 1e3:.0f} µs"
    stats = recorder.drivers[0].stats()
    assert stats["samples_lost"] == 0 and stats["resets"] == 0 and stats["crc_errors"] == 0
    assert abs(float(stats["clock_drift_ppm"]) + 100) < 40


def test_faults_are_counted_exactly_and_nothing_else_is_lost(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire(
        "--rate",
        "500",
        "--seconds",
        "5",
        "--drop-every",
        "37",
        "--corrupt-every",
        "53",
        "--garbage-every",
        "11",
        "--jitter-ms",
        "2",
        "--reset-at",
        "2.0",
        "--unplug-at",
        "3.2",
        "--unplug-for",
        "0.7",
    )
    out = tmp_path / "faults.mcap"
    report, recorder = record_until_fake_ends(fake, tire_rig(fake.link, 500), out)
    delivered = np.array(report["delivered"])
    stamps, values, _, _ = read_accel(out)
    np.testing.assert_allclose(values, np.array(report["counts"])[delivered] * LSB_G * G0, rtol=1e-12)

    stats = recorder.drivers[0].stats()
    frames_per_s = 100
    assert stats["crc_errors"] == len(report["frames_corrupted"]) > 0
    assert stats["resets"] == 1 == len(report["resets"])
    assert stats["disconnects"] == 2 and stats["reconnects"] == 1  # the unplug, then the fake ending
    assert stats["garbage_bytes"] >= report["garbage_bytes"]
    # lost = dropped + corrupted + undelivered while unplugged, except frames lost exactly at the
    # reset (the counter restarts, so they cannot be told from the reset) and after the last one
    idx = np.arange(report["frames"])
    lost_frames = sorted(
        set(report["frames_dropped"]) | set(report["frames_corrupted"]) | set(report["frames_undelivered"])
    )
    last_good = int(idx[delivered[:: report["frame_samples"]]].max())
    first_good = int(idx[delivered[:: report["frame_samples"]]].min())
    inner = [k for k in lost_frames if first_good < k < last_good]
    assert stats["samples_lost"] == len(inner) * report["frame_samples"]
    assert len(report["frames_undelivered"]) > 0.5 * frames_per_s  # the unplug really lost frames
    info = log_info(out)
    accel_topic = next(t for t in info.topics if t.topic == "/tire/fr/accel")
    assert accel_topic.sequence_missing == stats["samples_lost"]
    assert info.devices["tire_fr"]["reconnects"] == 1
    assert np.all(np.diff(stamps[: len(stamps) // 3]) > 0)
