"""The rotating in-tire ADXL375: wheel frequency, centripetal level, contact patch, ADXL375 counts, road feel."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from sovkit.drivers.tire.adxl375 import COUNT_MAX, G0, LSB_G
from sovkit.drivers.tire.frame import FrameV1Parser
from sovkit.sim.devices import TireDevice
from sovkit.sim.fakes.tire import to_counts
from sovkit.sim.scenario import parse_scenario
from sovkit.sim.world.road import RoadSurface
from sovkit.sim.world.tire import TireSignal
from sovkit.sim.world.vehicle import SpeedProfile

RATE = 500.0


def model(speed: float, road: str = "asphalt", **tire: Any) -> TireSignal:
    """A tire on a long straight road at a constant ``speed`` (after a 4 m/s² run-up)."""
    phases: list[dict[str, Any]] = [{"phase": "cruise", "duration": 30}]
    if speed > 0:
        phases.insert(0, {"phase": "accelerate", "to": speed, "accel": 4.0})
    sc = parse_scenario(
        {
            "scenario": "t",
            "seed": 5,
            "route": [{"road": road, "length": 3000}],
            "speed": phases,
            "tires": [{"wheel": "fr", **tire}],
        }
    )
    profile = SpeedProfile(sc.speed)
    return TireSignal(sc, sc.tires[0], RoadSurface(sc, cache=3), profile)


def cruise_window(sig: TireSignal, seconds: float) -> np.ndarray:
    t_start = float(sig.profile.pieces[1].t0 if len(sig.profile.pieces) > 1 else 0.0) + 0.5
    return t_start + np.arange(int(seconds * RATE)) / RATE


def fundamental(x: np.ndarray, fs: float, f_lo: float, f_hi: float) -> float:
    """The strongest periodicity (Hz) by autocorrelation, with sub-sample (parabolic) peak."""
    x = x - x.mean()
    ac = np.correlate(x, x, mode="full")[len(x) - 1 :]
    lags = np.arange(int(fs / f_hi), int(fs / f_lo) + 1)
    k = int(lags[np.argmax(ac[lags])])
    a, b, c = ac[k - 1], ac[k], ac[k + 1]
    return float(fs / (k + 0.5 * (a - c) / (a - 2 * b + c)))


@pytest.mark.parametrize("speed", [5.0, 12.0, 22.0])
def test_dominant_wheel_frequency_is_v_over_2_pi_r(speed: float) -> None:
    sig = model(speed)
    t = cruise_window(sig, 4.0)
    acc = sig.accel(t)
    f_w = speed / (2 * np.pi * sig.r_e)
    for axis in (0, 1):  # radial and tangential
        assert fundamental(acc[:, axis], RATE, 0.6 * f_w, 1.6 * f_w) == pytest.approx(f_w, rel=0.01)
    spec = np.abs(np.fft.rfft((acc[:, 1] - acc[:, 1].mean()) * np.hanning(len(t))))
    f = np.fft.rfftfreq(len(t), 1 / RATE)
    below = f < 1.5 * f_w  # gravity turning with the wheel: the one line below the patch harmonics
    assert f[below][np.argmax(spec[below])] == pytest.approx(f_w, abs=1.5 / 4.0)
    peaks = f[np.argsort(spec)[-5:]]  # the strongest lines are harmonics of the wheel frequency
    assert np.all(np.abs(peaks - np.round(peaks / f_w) * f_w) < 1.5 * (f[1] - f[0]))


@pytest.mark.parametrize("speed", [6.0, 10.0])
def test_radial_mean_is_the_centripetal_acceleration(speed: float) -> None:
    """The patch takes centripetal acceleration away and its edges give it back: the mean stays ω² r_s.

    (Above ~12 m/s the edge peaks clip at 200 g and the mean falls below ω² r_s, as on a real sensor.)
    """
    sig = model(speed)
    t = cruise_window(sig, 6.0)
    radial = sig.accel(t)[:, 0]
    assert radial.mean() == pytest.approx((speed / sig.r_e) ** 2 * sig.r_s, rel=0.01)


def test_contact_patch_once_per_revolution() -> None:
    """At 5 m/s the patch lasts ~24 ms: 12 samples near 0 g radial, one dip per revolution."""
    sig = model(5.0)
    t = cruise_window(sig, 8.0)
    radial = sig.accel(t)[:, 0]
    baseline = np.median(radial)
    low = radial < 0.35 * baseline
    dips = np.count_nonzero(low[1:] & ~low[:-1])
    revolutions = 8.0 * 5.0 / (2 * np.pi * sig.r_e)
    assert abs(dips - revolutions) <= 1.5
    run = np.diff(np.flatnonzero(np.diff(np.concatenate([[0], low.astype(int), [0]]))))[::2]
    patch_s = run.mean() / RATE
    assert 0.6 * sig.patch / 5.0 < patch_s < 1.4 * sig.patch / 5.0  # length / speed
    assert radial.max() > 1.6 * baseline  # leading and trailing edge peaks


def test_standstill_is_gravity_plus_sensor_noise() -> None:
    sig = model(0.0, noise_g=0.08, tread_noise_g=0.0)
    acc = sig.accel(np.arange(5000) / RATE)
    phase = np.radians(sig.tire.phase_deg)
    assert acc[:, 0].mean() == pytest.approx(G0 * np.cos(phase), abs=0.05)
    assert acc[:, 0].std() == pytest.approx(0.08 * G0, rel=0.15)


def test_quantised_to_49_mg_and_saturated_at_200_g() -> None:
    """At 30 m/s (v²/r ≈ 290 g) the radial axis sits at the ADXL375's ±200 g limit; counts are 49 mg steps."""
    speed = [{"phase": "accelerate", "to": 30.0, "accel": 6.0}, {"phase": "cruise", "duration": 5}]
    sc = parse_scenario({"scenario": "t", "route": [{"road": "asphalt", "length": 5000}], "speed": speed})
    sig = TireSignal(sc, sc.tires[0], RoadSurface(sc, cache=3), SpeedProfile(sc.speed))
    t0 = 1_000_000_000_000
    device = TireDevice(sc, sc.tires[0], sig, t0, t0 + 8_000_000_000)
    parser = FrameV1Parser()
    frames = [f for _, data in device.events() for f in parser.feed(data)]
    counts = np.concatenate([f.counts for f in frames])
    assert parser.crc_errors == 0 and len(counts) == 8 * 500 // 5 * 5
    fast = counts[-1500:, 0]  # the last 3 s, at 30 m/s
    assert np.abs(counts).max() == COUNT_MAX  # 4081 counts = 199.97 g, never beyond
    assert np.mean(fast == COUNT_MAX) > 0.7
    accel = np.array([[0.0, 10.0, -3.3], [1e4, -1e4, 0.024 * G0]])
    c = to_counts(accel)
    assert c.tolist() == [[0, round(10.0 / (LSB_G * G0)), round(-3.3 / (LSB_G * G0))], [COUNT_MAX, -COUNT_MAX, 0]]
    slow = model(8.0).accel(np.arange(500) / RATE + 5.0)
    steps = np.diff(np.unique(to_counts(slow)[:, 1]))
    assert steps.min() == 1  # every count value is reachable: 49 mg resolution, no coarser


def test_rough_roads_shake_the_tire_more() -> None:
    """Outside the patch, vibration above 30 Hz grows from asphalt to gravel at the same speed."""
    levels = {}
    for road in ("asphalt", "dirt", "gravel"):
        sig = model(10.0, road)
        t = cruise_window(sig, 4.0)
        acc = sig.accel(t)
        radial = acc[:, 0] - np.convolve(acc[:, 0], np.ones(9) / 9, mode="same")
        theta = np.angle(np.exp(1j * sig.wheel_angle(t)))
        outside = np.abs(theta) > 1.0
        levels[road] = float(np.std(radial[outside][10:-10]))
    assert levels["asphalt"] < levels["dirt"] < levels["gravel"]
    assert levels["gravel"] > 1.5 * levels["asphalt"]


def test_same_scenario_time_same_signal_whatever_the_call_pattern() -> None:
    """Simulator and real-time fake ask at different times and in different chunks; the signal is one function."""
    a, b = model(9.0), model(9.0)
    t = 3.0 + np.arange(1000) / RATE
    whole = a.accel(t)
    pieces = np.concatenate([b.accel(t[i : i + 5]) for i in range(0, len(t), 5)])
    assert np.allclose(whole, pieces)
    c = model(9.0)
    late = c.accel(t[500:])  # a fake that starts later
    assert np.allclose(late, whole[500:])
