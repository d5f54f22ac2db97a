"""The first stamps of a drive: the tire protocol's default stamping hold against truth (no real time)."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.drivers.tire.frame import encode_frame_v1
from sovkit.drivers.tire.serial import TireSerialConfig, TireSerialProtocol
from sovkit.schemas.imu import ImuCodec

RATE, N = 3200.0, 32  # the 3200 Hz pty test's stream: frames of 32 samples, 100 frames/s


def stamp_errors(seed: int, seconds: float, *, jitter_ms: float = 4.0, drift_ppm: float = 100.0) -> npt.NDArray[Any]:
    """Stamp minus true time of every sample: frames as `sov fake tire` sends them, each received
    ``uniform(0, jitter_ms)`` after its last sample (in order), fed to the protocol with its defaults."""
    rng = np.random.default_rng(seed)
    period = 1e9 / RATE
    proto = TireSerialProtocol(TireSerialConfig(kind="tire-serial", port="loop://", wheel="fr", rate=RATE))
    host0, received, records, truth = 10**12, 0, [], []
    counts = np.zeros((N, 3), dtype=np.int16)
    for k in range(int(seconds * RATE / N)):
        t = host0 + (k * N + np.arange(N)) * period  # true sample times
        received = max(received, int(t[-1] + rng.uniform(0, jitter_ms * 1e6)))
        dev_us = int((t[0] - host0) * (1 + drift_ppm * 1e-6) // 1000)
        records += proto.feed(encode_frame_v1(k, dev_us, round(1e6 / RATE), counts), received)
        truth.extend(t.astype(np.int64))
    records += proto.flush(received)
    stamps, _ = ImuCodec("tire_fr").decode([r.data for r in records if r.topic == "/tire/fr/accel"])
    return np.asarray(stamps - np.asarray(truth), dtype=np.int64)


def test_first_second_of_stamps_is_as_good_as_the_settled_model() -> None:
    # With a 1 s hold the first frames were stamped by a model of 4-5 buckets: it could take a
    # short steep edge of their hull for the drift (930 ppm) or have no low bucket yet, so the
    # first 0.1 s of a drive came out up to 0.49 ms off over these seeds (the pty test's 555 µs).
    # With the 2 s default the first second is within 0.19 ms, like the settled stamps.
    worst = max(int(np.abs(stamp_errors(seed, 3.2)[: int(RATE)]).max()) for seed in range(60))
    assert worst < 300_000, f"first second: worst stamp error {worst / 1e3:.0f} µs"


def test_settled_stamps_stay_within_the_envelope_of_the_jitter() -> None:
    errors = np.concatenate([np.abs(stamp_errors(seed, 8.0)[int(2 * RATE) :]) for seed in range(5)])
    assert errors.max() < 250_000, f"settled: worst stamp error {errors.max() / 1e3:.0f} µs"
    assert np.median(errors) < 60_000  # most stamps sit on the envelope: typically tens of µs
