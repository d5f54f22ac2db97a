"""Scenario files: validation with field paths, packaged scenarios, the speed profile."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sovkit.errors import ConfigError
from sovkit.sim.scenario import load_scenario, packaged_scenario, parse_scenario, scenario_yaml
from sovkit.sim.world.vehicle import QuarterCar, SpeedProfile

BASE: dict[str, Any] = {
    "scenario": "s",
    "route": [{"road": "asphalt", "length": 100}],
    "speed": [{"phase": "accelerate", "to": 10.0}, {"phase": "cruise", "duration": 10}],
}


@pytest.mark.parametrize("name", ["default", "night", "stop-and-go"])
def test_packaged_scenarios_load(name: str) -> None:
    sc, text = load_scenario(packaged_scenario(name))
    assert sc.route and text.startswith("#")
    assert SpeedProfile(sc.speed).period > 30
    again = parse_scenario(__import__("yaml").safe_load(scenario_yaml(sc)))  # every field round-trips
    assert again == sc


def test_default_covers_the_six_road_types_by_day_and_some_by_night() -> None:
    sc, _ = load_scenario(None)
    assert {s.road for s in sc.route} == {"asphalt", "cement", "brick", "dirt", "gravel", "muddy"}
    assert {s.lighting for s in sc.route} == {"day", "night"}
    profile = SpeedProfile(sc.speed)
    assert profile.lap_distance == pytest.approx(sc.route_length, rel=0.1)  # one drive covers the route once


@pytest.mark.parametrize(
    ("change", "where", "allowed"),
    [
        ({"route": [{"road": "sand", "length": 10}]}, "route[0].road", "'asphalt'"),
        ({"route": [{"road": "brick", "length": 10, "lighting": "dusk"}]}, "route[0].lighting", "'night'"),
        ({"route": [{"road": "brick", "length": 1}]}, "route[0]", "5..100000"),
        ({"route": [{"road": "brick", "length": 10, "iso_class": "Z"}]}, "route[0]", "A..H"),
        ({"speed": [{"phase": "warp", "duration": 1}]}, "speed[0].phase", "'cruise'"),
        ({"speed": [{"phase": "cruise"}]}, "speed[0]", "exactly one of"),
        ({"tires": [{"wheel": "rr"}]}, "<top>", "geometry.wheels"),
        ({"camera": {"width": 10}}, "camera", "16..4096"),
        ({"gnss": {"rate": 7}}, "gnss", "20"),
        ({"gnss": {"quality": [{"start": 5, "end": 1, "fix": "rtk-float"}]}}, "gnss.quality[0]", "start < end"),
        ({"colour": "red"}, "colour", "allowed: scenario"),
    ],
)
def test_bad_fields_name_their_path_and_what_is_allowed(change: dict[str, Any], where: str, allowed: str) -> None:
    with pytest.raises(ConfigError) as err:
        parse_scenario({**BASE, **change})
    assert where in str(err.value) and allowed in str(err.value)


def test_inconsistent_speed_profile_is_reported_with_its_phase() -> None:
    sc = parse_scenario({**BASE, "speed": [{"phase": "accelerate", "to": 10.0}, {"phase": "accelerate", "to": 5.0}]})
    with pytest.raises(ConfigError, match=r"speed\[1\]\.to.*use brake"):
        SpeedProfile(sc.speed)
    standing = parse_scenario({**BASE, "speed": [{"phase": "cruise", "distance": 10}]})
    with pytest.raises(ConfigError, match=r"speed\[0\]\.distance"):
        SpeedProfile(standing.speed)


def test_files_that_cannot_be_read(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read scenario"):
        load_scenario(tmp_path / "missing.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("route: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_scenario(bad)
    with pytest.raises(ConfigError, match="packaged: default"):
        packaged_scenario("nope")


def test_speed_profile_is_exact_and_repeats() -> None:
    sc = parse_scenario(
        {
            **BASE,
            "speed": [
                {"phase": "stop", "duration": 2},
                {"phase": "accelerate", "to": 10.0, "accel": 2.0},
                {"phase": "cruise", "distance": 100},
                {"phase": "brake", "to": 2.0, "decel": 4.0},
                {"phase": "creep", "speed": 1.0, "duration": 3},
            ],
        }
    )
    p = SpeedProfile(sc.speed)
    assert [pc.phase for pc in p.pieces] == ["stop", "accelerate", "cruise", "brake", "creep", "creep", "brake"]
    assert p.distance(2.0 + 5.0) == pytest.approx(25.0)  # 0.5 a t²
    assert p.distance(7.0 + 10.0) == pytest.approx(125.0)
    t = np.linspace(0, 2 * p.period, 20001)
    s = p.distance(t)
    assert np.all(np.diff(s) >= -1e-12)  # never backwards, continuous at phase changes
    assert np.max(np.abs(np.diff(s))) < 10.0 * (t[1] - t[0]) + 1e-9
    assert p.distance(p.period + 7.0) == pytest.approx(p.lap_distance + 25.0)  # the second lap
    assert p.speed(-1.0) == 0.0 and p.distance(-1.0) == 0.0  # standing at the start before t = 0
    assert p.end_speed == 0.0  # ends at standstill (a final brake was added)


def test_quarter_car_modes_are_physical() -> None:
    sc = parse_scenario(BASE)
    qc = QuarterCar(sc.vehicle, 10_000.0)
    assert 1.0 < qc.body_hz < 1.6 and 10.0 < qc.wheel_hz < 15.0  # a passenger car's body and wheel-hop modes
    v = sc.vehicle
    zeta = v.damping / (2 * np.sqrt(v.spring_rate * v.sprung_mass))
    assert 0.2 < zeta < 0.45  # a road car's damper (the IRI golden car is a reference, not a car)
    road = np.full(60_000, 0.01)  # a 1 cm step held: the wheel settles, no force left
    acc, force = qc.step(np.concatenate([np.zeros(1000), road]))
    assert abs(acc[-1]) < 1e-4 * np.abs(acc).max() and abs(force[-1]) < 1e-4 * np.abs(force).max()
    assert np.abs(acc).max() == pytest.approx(v.tire_rate / v.unsprung_mass * 0.01, rel=0.01)  # k_t / m_u at impact
