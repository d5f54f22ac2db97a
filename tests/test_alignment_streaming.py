"""Streaming alignment equals offline `sov align` (RTK odometry) on the same log, fed in pieces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from sovkit.acquisition.reader import LogReader
from sovkit.alignment.feed import RecordFeed
from sovkit.alignment.pipeline import align_log, lever_arm
from sovkit.alignment.streaming import StreamingAligner
from sovkit.alignment.streams import load_streams
from sovkit.alignment.windows import WindowParams
from sovkit.record import Record
from tests.vtsyn_data import _run

SCENARIO = """
scenario: stream-test
seed: 4
route:
  - {road: asphalt, length: 60, lighting: day}
  - {road: gravel, length: 100, lighting: day}
speed:
  - {phase: stop, duration: 1}
  - {phase: accelerate, to: 9.0, accel: 3.0}
  - {phase: cruise, distance: 80}
  - {phase: brake, to: 5.0, decel: 2.0}
  - {phase: cruise, distance: 100}
gnss:
  quality:
    - {start: 8.0, end: 9.0, fix: rtk-float}
camera: {width: 64, height: 36, fps: 30}
"""
PARAMS = WindowParams(length=256, odometry="rtk", keyframe_every_m=2.0)


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("stream")
    (root / "sc.yaml").write_text(SCENARIO)
    _run(["simulate", str(root / "sc.yaml"), "--out", str(root / "d.mcap"), "--duration", "25", "-q"])
    return root / "d.mcap"


def stream(path: Path, batch: int) -> tuple[list, int]:
    """Feed the log's messages in file order, ``batch`` at a time, polling after each batch."""
    s = load_streams(path)
    aligner = StreamingAligner(PARAMS, lever_arm(s, PARAMS), every_m=PARAMS.keyframe_every_m)
    for t, road, light in zip(s.label_t.tolist(), *zip(*s.labels, strict=True), strict=True):
        aligner.add_label(t, road, light)  # a simulated log's labels come from /sim/truth
    feed = RecordFeed(aligner, s.wheel, s.camera)
    out, pending_peak, buf = [], 0, []
    for ch, msg in LogReader(path).messages():
        buf.append(Record(ch.topic, msg.log_time, msg.publish_time, msg.data, msg.sequence))
        if len(buf) >= batch:
            feed.feed(buf)
            buf = []
            out += aligner.poll()
            pending_peak = max(pending_peak, len(aligner.tactile.arrays()[0]))
    feed.feed(buf)
    return out + aligner.poll(final=True), pending_peak


@pytest.mark.parametrize("batch", [50, 997])
def test_online_windows_equal_offline(log: Path, batch: int) -> None:
    offline = align_log(log, PARAMS)
    assert len(offline.rows) > 20 and offline.rejected  # some windows, some rejected (float fix, stop, end)
    realised, kept = stream(log, batch)
    windows = [r.window for r in realised if r.window is not None]
    assert [w.t0_ns for w in windows] == [row["t0_ns"] for row in offline.rows]
    assert [(w.t1_ns, w.t2_ns, w.samples) for w in windows] == [
        (row["t1_ns"], row["t2_ns"], row["samples"]) for row in offline.rows
    ]
    np.testing.assert_allclose([w.s0_m for w in windows], [row["s0_m"] for row in offline.rows], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.stack([w.data for w in windows]), offline.tactile, rtol=0, atol=1e-4)
    reasons: dict[str, int] = {}
    for r in realised:
        if r.window is None:
            reasons[r.reason] = reasons.get(r.reason, 0) + 1
    assert reasons == offline.rejected
    assert kept < 25 * 500  # old tactile samples were dropped on the way (25 s of drive at 500 Hz)
