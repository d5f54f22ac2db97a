"""The online predictor's policy through its real input (records as the drivers emit them): deadlines,
late keyframes skipped (with a probe), a keyframe superseded while it waits, never a queue.

A stub model stands in for the network and advances a test clock by its compute time, so the
policy runs deterministically in one thread (no wall clock).
"""

from __future__ import annotations

import io
from typing import Any

import numpy as np
import pytest
from PIL import Image

from sovkit.acquisition.online import PROBE_AFTER, OnlinePredictor
from sovkit.alignment.windows import WindowParams
from sovkit.record import Record
from sovkit.schemas.registry import encoder, header

V = 10.0  # m/s: keyframes every 2 m = every 0.2 s, deadline (0.55 + 0.6) / 10 = 115 ms
LEVER = 0.55


class Clock:
    def __init__(self) -> None:
        self.t = 1_000_000_000_000

    def __call__(self) -> int:
        return self.t


class StubModel:
    model_id, sampler, steps = "stub", "ddim", 5

    def __init__(self, clock: Clock, compute_ms: float) -> None:
        self.clock, self.compute_ns = clock, int(compute_ms * 1e6)

    def predict(self, jpeg: bytes, speed_mps: float, seed: int = 0) -> Any:
        self.clock.t += self.compute_ns
        return np.zeros((3, 64), np.float32)

    def score(self, predicted: Any, realised: Any) -> dict[str, Any]:
        return {"freq_ssim": 1.0, "rmse": 0.0, "predicted_class": "", "realised_class": ""}


def frame(t: int, jpeg: bytes) -> Record:
    data = encoder("sensor_msgs/msg/CompressedImage")({"header": header(t, "front"), "format": "jpeg", "data": jpeg})
    return Record("/camera/front/image/compressed", t, t, data)


def velocity(t: int) -> Record:
    twist = {"linear": {"x": V, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}
    m = {"header": header(t, "gnss"), "twist": {"twist": twist, "covariance": [0.0] * 36}}
    return Record("/gnss/velocity", t, t, encoder("geometry_msgs/msg/TwistWithCovarianceStamped")(m))


@pytest.fixture(scope="module")
def jpeg() -> bytes:
    buf = io.BytesIO()
    Image.new("RGB", (32, 18), (90, 90, 90)).save(buf, "JPEG")
    return buf.getvalue()


def drive(
    compute_ms: float, jpeg: bytes, *, model_every: int = 1, seconds: float = 6.0
) -> tuple[OnlinePredictor, list]:
    """30 fps frames and 20 Hz speed at 10 m/s; the model takes the slot after every ``model_every`` frames."""
    clock = Clock()
    published: list[Record] = []
    p = OnlinePredictor(StubModel(clock, compute_ms), WindowParams(length=64), LEVER, "fr", "front", clock=clock)
    p.publish = published.extend
    start = clock.t
    for i in range(6 * 30):  # 6 s
        clock.t = max(clock.t, start + i * 33_333_333)
        batch = [frame(clock.t, jpeg)]
        if i % 3 == 0:
            batch.insert(0, velocity(clock.t - 20_000_000))
        p.process(batch)
        if (i + 1) % model_every == 0 and p._slot is not None:  # the model thread's turn
            kf, p._slot = p._slot, None
            p._predict(kf)
    return p, published


def test_a_fast_model_meets_every_deadline(jpeg: bytes) -> None:
    p, published = drive(40.0, jpeg)
    s = p.stats
    assert s.keyframes >= 25 and s.predictions == s.keyframes - s.skipped_slow == s.deadlines_met
    assert s.skipped_late == s.skipped_busy == 0 and len(published) == s.predictions


def test_a_model_slower_than_the_deadline_is_skipped_not_queued(jpeg: bytes) -> None:
    """150 ms > 115 ms: after the first (late) prediction the rest are skipped, but one in PROBE_AFTER + 1
    is still tried, so the estimate could recover; each published one says it was late."""
    p, published = drive(150.0, jpeg)
    s = p.stats
    moving = s.keyframes - s.skipped_slow
    assert s.deadlines_met == 0 and s.predictions + s.skipped_late == moving
    assert s.predictions == pytest.approx(moving / (PROBE_AFTER + 1), abs=1.5)
    assert len(published) == s.predictions


def test_a_keyframe_waiting_when_the_next_arrives_is_superseded(jpeg: bytes) -> None:
    """The model takes the slot only every 12 frames (0.4 s, two keyframes): one of each two is dropped."""
    p, _ = drive(40.0, jpeg, model_every=12)
    s = p.stats
    moving = s.keyframes - s.skipped_slow
    assert s.skipped_busy >= 0.4 * moving and s.predictions + s.skipped_busy + s.skipped_late == moving
