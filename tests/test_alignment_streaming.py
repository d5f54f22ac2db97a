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


class _SpeedModel:
    """Stands in for the network: records the speed each keyframe's prediction is conditioned on."""

    model_id, sampler, steps = "speed-probe", "ddim", 1

    def __init__(self) -> None:
        self.speeds: list[float] = []

    def predict(self, jpeg: bytes, speed_mps: float, seed: int = 0) -> np.ndarray:
        self.speeds.append(speed_mps)
        return np.zeros((3, PARAMS.length), np.float32)

    def score(self, predicted: np.ndarray, realised: np.ndarray) -> dict:
        return {"freq_ssim": 1.0, "rmse": 0.0, "predicted_class": "", "realised_class": ""}


def _live_speeds(path: Path, batch: int) -> tuple[dict[int, float], dict[int, set[int]]]:
    """t0 -> the speed `sov record --predict` gives the model when the log's messages come as the recorder
    receives them (by log time, ``batch`` at a time), and t0 -> the velocity stamps received by then."""
    from sovkit.acquisition.online import OnlinePredictor
    from sovkit.schemas.registry import decoder

    s = load_streams(path)
    model, published = _SpeedModel(), []
    p = OnlinePredictor(model, PARAMS, lever_arm(s, PARAMS), s.wheel, s.camera, every_m=2.0)
    p.publish = published.extend
    records = [Record(ch.topic, m.log_time, m.publish_time, m.data, m.sequence) for ch, m in LogReader(path).messages()]
    records.sort(key=lambda r: r.log_time)  # a simulated log holds GNSS batches up to ~1 s late in file order
    batches = [records[i : i + batch] for i in range(0, len(records), batch)]
    received: dict[int, set[int]] = {}
    vel = decoder("geometry_msgs/msg/TwistWithCovarianceStamped")
    seen: set[int] = set()
    for b in batches:
        for r in b:
            if r.topic == "/gnss/velocity":
                st = vel(r.data).header.stamp
                seen.add(st.sec * 1_000_000_000 + st.nanosec)
        for r in b:
            if r.topic == f"/camera/{s.camera}/image/compressed":
                received[r.publish_time] = set(seen)
    p.run_offline(batches)
    dec = decoder("sov_msgs/msg/TactilePrediction")
    out = {}
    for r in published:
        if r.topic == "/vtsyn/predicted":
            m = dec(r.data)
            out[m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec] = float(m.speed_mps)
    assert sorted(out.values()) == sorted(model.speeds)
    return out, received


@pytest.mark.parametrize("odometry", ["rtk", "fused"])
def test_the_dataset_condition_speed_is_the_speed_live_prediction_uses(log: Path, odometry: str) -> None:
    """Issue 29 item 3: each row's ``speed_t0_mps`` (the model's condition) is the RTK speed of the newest
    GNSS epoch at or before the frame's exposure, the very number the live predictor conditions on for
    that frame, whatever gives s(t); ``speed_mps`` (the mean over the window ahead) is not."""
    from sovkit.alignment.dataset import CONDITION_SPEED, condition_speed

    assert CONDITION_SPEED == "speed_t0_mps"
    offline = align_log(log, WindowParams(length=256, odometry=odometry, keyframe_every_m=0))
    by_t0 = {row["t0_ns"]: row for row in offline.rows}
    live, received = _live_speeds(log, 50)
    gnss_t = load_streams(log).gnss_t
    common = sorted(set(live) & set(by_t0))
    # the epoch at or before t0 had arrived with the frame (else live holds the one before: GNSS lags ~50 ms)
    arrived = [t for t in common if int(gnss_t[np.searchsorted(gnss_t, t, side="right") - 1]) in received[t]]
    assert len(arrived) > 20 and len(arrived) > 0.5 * len(common)
    assert [condition_speed(by_t0[t]) for t in arrived] == [live[t] for t in arrived]  # exactly
    assert all(by_t0[t]["speed_mps"] != live[t] for t in arrived)


def test_speed_at_exposure_holds_the_last_epoch_and_never_looks_ahead(log: Path) -> None:
    """On the accelerating stretch the speed at t0 is below the mean over the road ahead, braking above."""
    offline = align_log(log, PARAMS)
    s = load_streams(log)
    t_cruise = int(s.gnss_t[np.argmax(s.speed > 8.9)])  # end of the 0 -> 9 m/s acceleration
    t_brake = int(s.gnss_t[np.flatnonzero((s.gnss_t > t_cruise + 5_000_000_000) & (s.speed < 8.5))[0]])
    accel = [r for r in offline.rows if r["t0_ns"] < t_cruise - 200_000_000]
    brake = [r for r in offline.rows if t_brake + 200_000_000 < r["t0_ns"] and r["speed_t0_mps"] > 6.0]
    assert len(accel) >= 3 and len(brake) >= 3
    assert all(r["speed_t0_mps"] < r["speed_mps"] - 0.5 for r in accel)
    assert all(r["speed_t0_mps"] > r["speed_mps"] + 0.2 for r in brake)
    for r in offline.rows:  # the newest epoch at or before t0, held
        i = int(np.searchsorted(s.gnss_t, r["t0_ns"], side="right")) - 1
        assert r["speed_t0_mps"] == s.speed[i]


def test_one_pass_and_two_pass_alignment_give_the_same_pairs(log: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A small log keeps its JPEGs from the first read; a large one reads the keyframes' JPEGs again: same pairs."""
    from sovkit.alignment import streams

    assert streams.inline_jpegs([log])  # this log is small: one pass
    one = align_log(log, PARAMS)
    monkeypatch.setattr(streams, "INLINE_JPEG_BYTES", 0)  # as if it were large: headers first, JPEGs after
    assert not streams.inline_jpegs([log]) and load_streams(log).frames.blobs is None
    two = align_log(log, PARAMS)
    assert len(one.rows) > 20 and one.rows == two.rows and one.jpegs == two.jpegs
    assert all(j[:2] == b"\xff\xd8" for j in one.jpegs)  # JPEG bytes, not CDR messages
    np.testing.assert_array_equal(one.tactile, two.tactile)
