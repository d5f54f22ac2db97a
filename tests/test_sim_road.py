"""The simulated road: ISO 8608 spectra per class, road-type features, seamless deterministic tiles."""

from __future__ import annotations

import itertools
from typing import Any

import numpy as np
import pytest
from scipy import signal

from sovkit.sim.scenario import parse_scenario
from sovkit.sim.world.road import RoadSurface
from sovkit.sim.world.route import DX, ISO_GD, NX, ROAD_CLASS, TILE_LEN, class_gd

TRACK_Y = -0.78  # the front-right wheel


def scenario(route: list[dict[str, Any]], **extra: Any) -> Any:
    return parse_scenario({"scenario": "t", "route": route, "speed": [{"phase": "cruise", "duration": 5}], **extra})


def psd_fit(profile: np.ndarray, lo: float, hi: float, nperseg: int) -> tuple[float, float]:
    """(slope w, Gd(n0) in m³) of a least-squares fit of log PSD in octave-ish bins over [lo, hi] cycles/m."""
    f, p = signal.welch(profile - profile.mean(), fs=1 / DX, nperseg=nperseg)
    edges = np.geomspace(lo, hi, 14)
    fc, pc = [], []
    for a, b in itertools.pairwise(edges):
        sel = (f >= a) & (f < b)
        if sel.any():
            fc.append(np.exp(np.mean(np.log(f[sel]))))
            pc.append(np.mean(p[sel]))
    slope, level = np.polyfit(np.log(np.array(fc) / 0.1), np.log(pc), 1)
    return -float(slope), float(np.exp(level))


def test_class_means_are_the_iso_8608_values() -> None:
    assert [ISO_GD[c] / 1e-6 for c in "ABCDEFGH"] == pytest.approx([16, 64, 256, 1024, 4096, 16384, 65536, 262144])
    assert class_gd("A-B") == pytest.approx(32e-6)
    assert ROAD_CLASS == {"asphalt": "A", "cement": "A-B", "brick": "B", "dirt": "C", "gravel": "D", "muddy": "D-E"}


def test_every_iso_class_has_its_slope_and_level() -> None:
    """One segment per class A..H; the wheel-track profile of each fits Gd(n0)(n/n0)^-2 inside the class."""
    length = 96.0
    classes = "ABCDEFGH"
    sc = scenario([{"road": "asphalt", "length": length, "iso_class": c} for c in classes])
    road = RoadSurface(sc, cache=2)
    n_tiles = round(len(classes) * length / TILE_LEN)
    profile = road.track(0, n_tiles * NX, TRACK_Y).astype(np.float64)
    per = round(length / DX)
    margin = round(2.0 / DX)  # skip the cross-fades between segments
    for i, c in enumerate(classes):
        part = profile[i * per + margin : (i + 1) * per - margin]
        w, gd = psd_fit(part, 0.08, 10.0, 1024)
        assert w == pytest.approx(2.0, abs=0.25), f"class {c}: slope {w:.2f}"
        assert ISO_GD[c] / 2 < gd < ISO_GD[c] * 2, f"class {c}: Gd(n0) {gd / 1e-6:.1f} e-6 outside the class"


def test_long_profile_matches_the_class_down_to_the_long_waves() -> None:
    """Asphalt over 320 m: slope 2 and class A level from 0.03 to 10 cycles/m (1D and 2D parts together)."""
    road = RoadSurface(scenario([{"road": "asphalt", "length": 5000}]), cache=2)
    profile = road.track(0, 20 * NX, TRACK_Y).astype(np.float64)
    w, gd = psd_fit(profile, 0.03, 10.0, 4096)
    assert w == pytest.approx(2.0, abs=0.15)
    assert gd == pytest.approx(ISO_GD["A"], rel=0.3)


@pytest.mark.parametrize(("road", "cls"), [("dirt", "C"), ("gravel", "D"), ("muddy", "D-E"), ("brick", "B")])
def test_road_types_keep_their_class_under_the_features(road: str, cls: str) -> None:
    """Stones, ruts and joints add short waves; below 1 cycle/m the road type's class remains."""
    surface = RoadSurface(scenario([{"road": road, "length": 5000}]), cache=2)
    profile = surface.track(0, 8 * NX, TRACK_Y).astype(np.float64)
    w, gd = psd_fit(profile, 0.08, 1.0, 2048)
    assert class_gd(cls) / 2 < gd < class_gd(cls) * 2, f"{road}: Gd(n0) {gd / 1e-6:.0f} e-6, class {cls}"
    assert w == pytest.approx(2.0, abs=0.4)


def test_brick_joints_and_cement_slabs_are_periodic_in_the_tire_track() -> None:
    brick = RoadSurface(scenario([{"road": "brick", "length": 2000}]), cache=2).track(0, 4 * NX, TRACK_Y)
    f, p = signal.welch(brick.astype(np.float64), fs=1 / DX, nperseg=1024)
    band = (f > 7) & (f < 13)
    peak = f[band][np.argmax(p[band])]
    assert peak == pytest.approx(10.0, abs=0.2)  # a joint every 0.1 m
    assert p[band].max() > 20 * np.median(p[(f > 5) & (f < 15)])
    cement = RoadSurface(scenario([{"road": "cement", "length": 2000}]), cache=2).track(0, 4 * NX, TRACK_Y)
    x = np.arange(len(cement)) * DX
    joints = np.abs(np.mod(x + DX / 2, 4.5) - DX / 2) < DX  # texels on a transverse joint
    hp = cement - np.convolve(cement, np.ones(25) / 25, mode="same")
    assert hp[joints].mean() < hp[~joints].mean() - 0.002  # 6 mm sealed grooves


def test_potholes_and_bumps_are_where_the_scenario_puts_them() -> None:
    events = [
        {"kind": "pothole", "at": 40.0, "y": TRACK_Y, "depth": 0.05, "length": 0.6, "width": 0.6},
        {"kind": "bump", "at": 70.0, "height": 0.08, "length": 0.5},
    ]
    road = RoadSurface(scenario([{"road": "asphalt", "length": 200}], events=events), cache=4)
    h = road.track(0, 6 * NX, TRACK_Y).astype(np.float64)
    x = np.arange(len(h)) * DX
    base = np.convolve(h, np.ones(151) / 151, mode="same")
    d = h - base
    assert d[np.abs(x - 40.0) < 0.1].mean() < -0.03
    assert d[np.abs(x - 70.0) < 0.05].mean() > 0.05
    other = RoadSurface(scenario([{"road": "asphalt", "length": 200}], events=events), cache=4)
    off_track = other.track(0, 6 * NX, 1.5).astype(np.float64)  # 2.3 m to the left: the bump only
    d2 = off_track - np.convolve(off_track, np.ones(151) / 151, mode="same")
    assert abs(d2[np.abs(x - 40.0) < 0.1].mean()) < 0.01
    assert d2[np.abs(x - 70.0) < 0.05].mean() > 0.05


def test_tiles_are_seamless_and_repeatable() -> None:
    sc = scenario([{"road": "gravel", "length": 30}, {"road": "asphalt", "length": 30}])
    a, b = RoadSurface(sc), RoadSurface(sc)
    for i in (0, 3, 1):
        assert np.array_equal(a.tile(i).height, b.tile(i).height)
        assert np.array_equal(a.tile(i).albedo, b.tile(i).albedo)
    other = RoadSurface(
        parse_scenario(
            {
                "scenario": "t",
                "seed": 99,
                "route": [{"road": "gravel", "length": 30}],
                "speed": [{"phase": "cruise", "duration": 5}],
            }
        )
    )
    assert not np.allclose(other.tile(0).height, a.tile(0).height)
    h = a.track(0, 4 * NX, TRACK_Y).astype(np.float64)
    steps = np.abs(np.diff(h))
    for boundary in (NX, 2 * NX, 3 * NX):  # no jump where tiles meet
        assert steps[boundary - 1] < np.percentile(steps, 99.5)
    h2 = a.track(-3 * NX, 2 * NX, TRACK_Y)  # before the start: the route's last lap
    assert np.isfinite(h2).all()


def test_albedo_carries_the_road_type() -> None:
    sc = scenario([{"road": r, "length": 16} for r in ("asphalt", "cement", "brick", "dirt", "gravel", "muddy")])
    road = RoadSurface(sc)
    centre = slice(200, 312)  # columns of the carriageway
    means = [road.tile(i).albedo[100:700, centre].reshape(-1, 3).mean(axis=0) for i in range(6)]
    for i in range(6):
        for j in range(i + 1, 6):
            assert np.abs(means[i] - means[j]).max() > 0.03
