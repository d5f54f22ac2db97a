"""Issue 11, faults 1 and 4 through a real pty: bursts of resets never end a tire stream."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from tests.conftest import tire_rig
from tests.test_record_pty import read_accel, record_until_fake_ends, to_monotonic


@pytest.mark.realtime
def test_corrupted_ascii_counters_inside_the_hold_do_not_end_the_stream(fake_tire: Any, tmp_path: Path) -> None:
    # a counter far ahead every 20th frame (5 a second at 500 Hz / 5 lines a frame): once each
    # one was a reset and the next good line another (~10 segments inside every 1 s hold), and a
    # reset counts no loss; now each is a lone jump, put back where the gap it left says
    fake = fake_tire("--rate", "500", "--format", "ascii", "--seconds", "4", "--corrupt-time-every", "20")
    out = tmp_path / "ascii.mcap"
    report, recorder = record_until_fake_ends(fake, tire_rig(fake.link, 500, format="ascii"), out)
    stats = recorder.drivers[0].stats()
    assert stats.get("crashes", 0) == 0 and "failure" not in stats
    delivered = np.array(report["delivered"])
    n = report["frame_samples"]
    corrupted = sum(bool(delivered[k * n]) for k in report["frames_time_corrupted"])
    assert corrupted >= 15
    assert stats["resets"] == 0 and stats["late_frames"] == 0
    assert stats["repaired_frames"] == corrupted
    stamps, _, seqs, session, _ = read_accel(out)
    # every line reached the log (the corrupted ones too: only their counter was wrong), in its place
    assert len(stamps) == int(delivered.sum())
    first = int(np.argmax(delivered))
    np.testing.assert_array_equal(np.flatnonzero(delivered), first + np.asarray(seqs) - seqs[0])
    # and the stream went on to the end of the drive, stamped on the host timeline
    true_ns = np.array(report["true_ns"])
    mono = to_monotonic(
        stamps, int(session["timebase_anchor_realtime_ns"]), int(session["timebase_anchor_monotonic_ns"])
    )
    truth = to_monotonic(
        true_ns[delivered], report["timebase_anchor_realtime_ns"], report["timebase_anchor_monotonic_ns"]
    )
    assert np.abs(mono - truth).max() < 20_000_000  # the repaired lines too


@pytest.mark.realtime
def test_a_burst_of_frame_v1_reboots_is_followed_segment_by_segment(fake_tire: Any, tmp_path: Path) -> None:
    # the first reboot jumps back from 50 min of uptime, the next five come 0.15 s apart:
    # counters that step back less than the 2 s latency limit are resets too, not latency
    fake = fake_tire(
        "--rate",
        "500",
        "--seconds",
        "4",
        "--counter-start-us",
        "3000000000",
        "--reset-at",
        "1.5",
        "--reset-count",
        "6",
        "--reset-every",
        "0.15",
    )
    out = tmp_path / "reboots.mcap"
    report, recorder = record_until_fake_ends(fake, tire_rig(fake.link, 500), out)
    stats = recorder.drivers[0].stats()
    assert stats.get("crashes", 0) == 0 and "failure" not in stats
    assert len(report["resets"]) == 6
    assert stats["resets"] == 6
    assert stats["late_frames"] <= 5  # a short step back is confirmed by the next frame
    stamps, _, _, session, _ = read_accel(out)
    delivered = np.array(report["delivered"])
    n = report["frame_samples"]
    assert len(stamps) == int(delivered.sum()) - stats["late_frames"] * n
    # the samples after the last reboot are stamped on their truth
    true_ns = np.array(report["true_ns"])[delivered]
    last_reset = report["resets"][-1]
    tail = true_ns >= last_reset + 300_000_000
    mono = to_monotonic(
        stamps, int(session["timebase_anchor_realtime_ns"]), int(session["timebase_anchor_monotonic_ns"])
    )
    truth = to_monotonic(true_ns, report["timebase_anchor_realtime_ns"], report["timebase_anchor_monotonic_ns"])
    k = int(tail.sum())
    assert k > 500
    err = mono[-k:] - truth[-k:]
    assert np.abs(err).max() < 3_000_000, f"max stamp error {np.abs(err).max() / 1e6:.2f} ms"
