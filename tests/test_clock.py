"""ClockModel: lower-envelope fit, drift, unwrapping, resets."""

from __future__ import annotations

import numpy as np
import pytest

from sovkit.clock import ClockModel

HOST0 = 1_700_000_000_000_000_000


def simulate(
    model: ClockModel,
    seconds: float,
    *,
    drift_ppm: float,
    jitter_ms: float,
    rate: float = 100.0,
    tick_ns: int = 1000,
    wrap: int | None = 1 << 32,
    start_ticks: int = 0,
    seed: int = 0,
):
    """Observe a device whose counter runs (1+drift) fast; return true and mapped host times."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, seconds, 1 / rate)
    true_host = HOST0 + (t * 1e9).astype(np.int64)
    dev_ns = (t * 1e9 * (1 + drift_ppm * 1e-6)).astype(np.int64)
    ticks = start_ticks + dev_ns // tick_ns
    if wrap:
        ticks %= wrap
    recv = true_host + (rng.uniform(0, jitter_ms * 1e6, len(t))).astype(np.int64) + 50_000
    unwrapped = [model.observe(int(k), int(h)).device_ns for k, h in zip(ticks, recv, strict=True)]
    return true_host, np.asarray(unwrapped), recv


@pytest.mark.parametrize("drift_ppm", [-100.0, 0.0, 100.0])
def test_lower_envelope_recovers_true_times_despite_jitter(drift_ppm: float) -> None:
    model = ClockModel()
    true_host, dev, recv = simulate(model, 20.0, drift_ppm=drift_ppm, jitter_ms=5.0)
    mapped = model.to_host(dev)
    err = mapped - true_host
    # receive-time error is 2.5 ms on average; the model's is the fixed 50 µs latency floor
    assert np.abs(recv - true_host).mean() > 2e6
    assert np.abs(err[-500:]).max() < 200_000
    assert model.fit.drift == pytest.approx(-drift_ppm * 1e-6 / (1 + drift_ppm * 1e-6), abs=10e-6)
    assert model.resets == 0


def test_u32_microsecond_counter_wrap_is_unwrapped() -> None:
    model = ClockModel(tick_ns=1000, wrap_ticks=1 << 32)
    start = (1 << 32) - 2_000_000  # wraps after 2 s
    true_host, dev, _ = simulate(model, 5.0, drift_ppm=0, jitter_ms=1.0, start_ticks=start)
    assert np.all(np.diff(dev) > 0)
    assert model.resets == 0
    assert np.abs(model.to_host(dev) - true_host).max() < 1_100_000


def test_u16_ten_microsecond_counter_wraps_every_655_ms() -> None:
    model = ClockModel(tick_ns=10_000, wrap_ticks=1 << 16)
    true_host, dev, _ = simulate(model, 5.0, drift_ppm=30, jitter_ms=2.0, rate=500, tick_ns=10_000, wrap=1 << 16)
    assert np.all(np.diff(dev) > 0)
    assert model.resets == 0
    assert np.abs(model.to_host(dev) - true_host)[-1000:].max() < 300_000


def test_device_reset_starts_a_new_segment() -> None:
    model = ClockModel()
    h = HOST0
    for i in range(300):  # 3 s at 100 Hz, counter from 5 s
        model.observe(5_000_000 + i * 10_000, h + i * 10_000_000)
    seg_before = model.segment
    obs = model.observe(1234, h + 300 * 10_000_000)  # MCU rebooted: counter restarts
    assert obs.reset and obs.segment == seg_before + 1 and model.resets == 1
    for i in range(1, 200):
        o = model.observe(1234 + i * 10_000, h + (300 + i) * 10_000_000)
        assert not o.reset
    # the old segment's fit is still there to stamp samples held from before the reset
    old = model.fit_for(seg_before)
    assert abs(int(old.to_host(100 * 10_000_000)) - (h + 100 * 10_000_000)) < 1000
    assert abs(int(model.to_host(199 * 10_000_000)) - (h + 499 * 10_000_000)) < 1000


def test_slow_drift_change_is_followed_by_the_sliding_window() -> None:
    model = ClockModel(window_ns=10_000_000_000)
    h, dev = HOST0, 0
    rng = np.random.default_rng(1)
    errors = []
    for i in range(6000):  # 60 s at 100 Hz; drift goes from +50 to -50 ppm
        drift = 50e-6 if i < 3000 else -50e-6
        dev += int(10_000_000 * (1 + drift))
        h += 10_000_000
        o = model.observe(dev // 1000, h + int(rng.uniform(0, 3e6)))
        errors.append(int(model.to_host(o.device_ns)) - h)
    assert model.fit.drift == pytest.approx(50e-6, abs=10e-6)  # host = dev*(1-drift)
    assert max(abs(e) for e in errors[-1000:]) < 300_000


def test_counters_report_drift_and_how_late_the_newest_frame_came() -> None:
    model = ClockModel()
    assert model.counters() == {"clock_drift_ppm": 0.0, "clock_offset_ms": 0.0}  # nothing seen yet
    rng = np.random.default_rng(4)
    for k in range(1000):  # 100 Hz for 10 s, 40 ppm fast, receive 2 ms + up to 1 ms of jitter
        dev_us = round(k * 10_000 * (1 + 40e-6))
        model.observe(dev_us, HOST0 + k * 10_000_000 + 2_000_000 + int(rng.uniform(0, 1e6)))
    assert model.counters()["clock_drift_ppm"] == pytest.approx(-40.0, abs=5.0)  # device fast: host/dev < 1
    assert 0.0 <= model.counters()["clock_offset_ms"] <= 1.1  # at most the jitter above the floor
    model.observe(1000 * 10_000 + 400, HOST0 + 1000 * 10_000_000 + 2_000_000 + 7_000_000)  # 7 ms late
    assert model.counters()["clock_offset_ms"] == pytest.approx(7.0, abs=0.6)


def test_envelope_slope_is_the_lower_hull_edge_under_the_mean() -> None:
    """Against brute force: of the lines through two points with all points on or above, the lowest on average."""
    from sovkit.clock import _envelope_slope

    rng = np.random.default_rng(7)
    for _ in range(60):
        n = int(rng.integers(4, 25))
        x = np.sort(rng.choice(np.arange(0, 4000, dtype=np.float64) * 2.5e8, n, replace=False))
        y = rng.uniform(0, 2e6, n) + x * rng.normal(0, 1e-4)
        best, slope = np.inf, 0.0
        for i in range(n):
            for j in range(i + 1, n):
                s = (y[j] - y[i]) / (x[j] - x[i])
                line = y[i] + s * (x - x[i])
                if np.all(y >= line - 1e-6 * (1 + np.abs(line))) and np.sum(y - line) < best:
                    best, slope = float(np.sum(y - line)), float(s)
        assert _envelope_slope(x, y) == pytest.approx(slope, rel=1e-9, abs=1e-15)


def test_to_host_maps_arrays_as_it_maps_one_time() -> None:
    """The vectorised mapping and the scalar one agree to the nanosecond; float device times are truncated."""
    from sovkit.clock import ClockFit

    rng = np.random.default_rng(3)
    for _ in range(200):
        fit = ClockFit(
            int(rng.integers(0, 10**9)), HOST0 + int(rng.integers(0, 10**12)), rng.normal(0, 1e6), rng.normal(0, 1e-4)
        )
        dev = (rng.uniform(-1e12, 1e13) + np.arange(32) * rng.uniform(1e3, 1e6)).astype(np.int64)
        mapped = fit.to_host(dev)
        assert mapped.dtype == np.int64
        assert mapped.tolist() == [fit.to_host_one(int(d)) for d in dev]
        assert np.array_equal(
            fit.to_host(dev + 0.75),
            fit.to_host(np.trunc(dev + 0.75).astype(np.int64)),  # toward zero, as a cast
        )


def test_median_of_the_fit_is_numpys() -> None:
    from sovkit.clock import _median

    rng = np.random.default_rng(11)
    for n in [*range(1, 12), 119, 120]:
        for scale in (1.0, 1e-9, 1e9):
            a = rng.normal(0, 1e6, n) * scale
            assert _median(a.tolist()) == float(np.median(a))
