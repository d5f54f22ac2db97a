"""The GNSS truth: route geometry, ENU -> WGS84, RTK noise per fix mode, quality changes, NMEA out."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from pynmeagps import NMEAReader

from sovkit.sim.scenario import Origin, parse_scenario
from sovkit.sim.world.gnss import WGS84_A, WGS84_E2, GnssTrajectory, RoutePath, enu_to_wgs84
from sovkit.sim.world.nmea import epoch_sentences
from sovkit.sim.world.vehicle import SpeedProfile

T0 = 1_700_000_000_000_000_000


def scenario(**extra: Any) -> Any:
    data: dict[str, Any] = {
        "scenario": "g",
        "route": [{"road": "asphalt", "length": 200.0}],
        "speed": [{"phase": "accelerate", "to": 10.0, "accel": 2.0}, {"phase": "cruise", "duration": 300}],
    }
    data.update(extra)
    return parse_scenario(data)


def to_enu(origin: Origin, lat: np.ndarray, lon: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Independent inverse (geodetic -> ECEF -> ENU), textbook formulas."""

    def ecef(la: Any, lo: Any, hh: Any) -> np.ndarray:
        la, lo = np.radians(la), np.radians(lo)
        n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(la) ** 2)
        return np.array(
            [
                (n + hh) * np.cos(la) * np.cos(lo),
                (n + hh) * np.cos(la) * np.sin(lo),
                (n * (1 - WGS84_E2) + hh) * np.sin(la),
            ]
        )

    d = ecef(lat, lon, h) - ecef(origin.lat, origin.lon, origin.alt)[:, None]
    la, lo = np.radians(origin.lat), np.radians(origin.lon)
    e = -np.sin(lo) * d[0] + np.cos(lo) * d[1]
    n = -np.sin(la) * np.cos(lo) * d[0] - np.sin(la) * np.sin(lo) * d[1] + np.cos(la) * d[2]
    u = np.cos(la) * np.cos(lo) * d[0] + np.cos(la) * np.sin(lo) * d[1] + np.sin(la) * d[2]
    return np.array([e, n, u])


def test_enu_to_wgs84_round_trips_to_a_millimetre() -> None:
    rng = np.random.default_rng(1)
    for origin in (Origin(31.28, 121.21, 12.0), Origin(-45.0, -70.0, 800.0), Origin(78.0, 15.6, 0.0)):
        enu = rng.uniform(-10_000, 10_000, (3, 50)) * np.array([[1], [1], [0.01]])
        lat, lon, h = enu_to_wgs84(origin, *enu)
        assert np.abs(to_enu(origin, lat, lon, h) - enu).max() < 1e-3


def test_route_geometry_arcs_and_laps() -> None:
    sc = scenario(
        route=[
            {"road": "asphalt", "length": 100.0},
            {"road": "brick", "length": 50 * np.pi, "turn_deg": 180.0},
            {"road": "asphalt", "length": 100.0},
            {"road": "dirt", "length": 50 * np.pi, "turn_deg": 180.0},
        ],
        gnss={"heading_deg": 90.0},
    )  # east first
    path = RoutePath(sc)
    e, n, h = path.pose(np.array([0.0, 100.0, 100 + 25 * np.pi, 100 + 50 * np.pi, 200 + 50 * np.pi]))
    assert e == pytest.approx([0, 100, 150, 100, 0], abs=1e-9)
    assert n == pytest.approx([0, 0, 50, 100, 100], abs=1e-9)
    assert np.degrees(h) == pytest.approx([0, 0, 90, 180, 180])
    lap = sc.route_length  # a closed loop: every lap starts where the first did
    e2, n2, _ = path.pose(np.array([lap, 2 * lap + 100.0, -lap + 100.0]))
    assert e2 == pytest.approx([0, 100, 100], abs=1e-6) and n2 == pytest.approx([0, 0, 0], abs=1e-6)
    open_route = RoutePath(scenario(route=[{"road": "asphalt", "length": 100.0, "turn_deg": 90.0}]))
    e3, n3, _ = open_route.pose(np.array([100.0, 200.0]))  # quarter circles, laps chained
    r = 100 / (np.pi / 2)
    assert (e3[0], n3[0]) == pytest.approx((r, -r), abs=1e-9) or (e3[0], n3[0]) == pytest.approx((r, r), abs=1e-9)
    assert np.hypot(e3[1], n3[1]) == pytest.approx(2 * r, abs=1e-6)


def test_rtk_noise_quality_changes_and_outages() -> None:
    quality = [
        {"start": 100, "end": 200, "fix": "rtk-float"},
        {"start": 200, "end": 205, "fix": "none"},
        {"start": 205, "end": 260, "fix": "single"},
    ]
    sc = scenario(gnss={"quality": quality})
    g = GnssTrajectory(sc, SpeedProfile(sc.speed), T0)
    errors: dict[int, list[tuple[float, float]]] = {4: [], 5: [], 1: []}
    speed_err = []
    for k in range(0, 20 * 260):
        epoch, truth = g.epoch(k)
        t = (epoch.utc_ns - T0) / 1e9
        expected = 0 if 200 <= t < 205 else 5 if 100 <= t < 200 else 1 if 205 <= t < 260 else 4
        assert epoch.quality == expected
        if epoch.quality == 0:
            continue
        d = to_enu(sc.gnss.origin, np.array([epoch.lat]), np.array([epoch.lon]), np.array([epoch.alt]))
        errors[epoch.quality].append((d[0, 0] - truth.east[0], d[1, 0] - truth.north[0]))
        if t > 10 and epoch.quality == 4:
            speed_err.append(epoch.speed_mps - truth.speed[0])
    fixed, flt, single = (np.array(errors[q]) for q in (4, 5, 1))
    assert 0.005 < fixed.std() < 0.025  # RTK fixed: 1-2 cm
    assert 0.08 < flt.std() < 0.6  # RTK float: 0.1-0.5 m
    assert 0.4 < single.std() < 3.0
    lag1 = np.corrcoef(fixed[:-1, 0], fixed[1:, 0])[0, 1]
    assert lag1 > 0.9  # receiver errors wander, they are not white
    assert np.std(speed_err) == pytest.approx(0.02, rel=0.4)
    again = GnssTrajectory(sc, SpeedProfile(sc.speed), T0)  # any process gets the same epoch
    assert again.epoch(3000)[0] == g.epoch(3000)[0]


def test_epochs_become_the_sentences_of_an_rtk_receiver() -> None:
    sc = scenario(gnss={"quality": [{"start": 5, "end": 6, "fix": "none"}], "rate": 20.0})
    g = GnssTrajectory(sc, SpeedProfile(sc.speed), T0 + 7_000_000)  # t0 off the 50 ms grid
    assert g.epoch_utc(0) % 50_000_000 == 0 and g.epoch_utc(0) >= g.t0_ns
    fixed, _ = g.epoch(60)
    text = epoch_sentences(fixed).decode()
    ids = [NMEAReader.parse(line).msgID for line in text.splitlines()]
    assert ids == ["GGA", "RMC", "VTG", "GST", "ZDA"]
    gga = NMEAReader.parse(text.splitlines()[0])
    assert gga.quality == 4 and gga.lat == pytest.approx(fixed.lat, abs=1e-8)
    none, _ = g.epoch(20 * 5 + 5)
    assert none.quality == 0
    assert NMEAReader.parse(epoch_sentences(none).decode().splitlines()[0]).lat == ""
