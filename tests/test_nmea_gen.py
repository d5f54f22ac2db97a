"""The NMEA generator and trajectories used by the fake receiver and the simulator."""

from __future__ import annotations

import datetime as dt
import functools
import itertools
import math
import random
from pathlib import Path

import pytest
from pynmeagps import NMEAReader

from sovkit.errors import ConfigError
from sovkit.sim.fakes.gnss import Burst, corrupt_checksum, split_bursts, strip_comments
from sovkit.sim.world.nmea import (
    SUPPORTED,
    GnssEpoch,
    Trajectory,
    TrajectoryPoint,
    epoch_sentences,
    load_trajectory,
    noisy_epoch,
    offset,
    radii,
)

T = 1_797_000_000_050_000_000


def test_every_sentence_is_crlf_terminated_with_a_valid_checksum() -> None:
    for q in (0, 1, 2, 4, 5, 6):
        e = GnssEpoch(
            T, -33.865143, 151.2099, 58.1, 13.7, 271.5, q, std_lat_m=0.01, std_lon_m=0.02, std_alt_m=0.03, age_s=1.4
        )
        data = epoch_sentences(e, "GP", SUPPORTED)
        lines = data.split(b"\r\n")
        assert lines[-1] == b"" and len(lines) == len(SUPPORTED) + 1
        for line in lines[:-1]:
            body, _, cs = line[1:].rpartition(b"*")
            assert functools.reduce(lambda a, b: a ^ b, body, 0) == int(cs, 16)
            assert len(line) <= 100  # 7-decimal minutes push GGA past NMEA's 82 characters, as on u-blox HP
        gga = NMEAReader.parse(lines[0] + b"\r\n")
        assert gga.quality == q and gga.time.microsecond == 50_000
        if q:
            assert abs(gga.lat - e.lat) < 2e-9 and abs(gga.lon - e.lon) < 2e-9 and gga.alt == pytest.approx(58.1)
            rmc = NMEAReader.parse(lines[1] + b"\r\n")
            assert rmc.status == "A" and rmc.spd * 1852 / 3600 == pytest.approx(13.7, abs=3e-4)
            assert rmc.date == dt.datetime.fromtimestamp(T // 10**9, dt.UTC).date()
            assert NMEAReader.parse(lines[3] + b"\r\n").stdLong == pytest.approx(0.02)
        else:
            assert gga.lat == "" and NMEAReader.parse(lines[1] + b"\r\n").status == "V"
    with pytest.raises(ValueError, match="can generate"):
        epoch_sentences(GnssEpoch(T, 0, 0, 0, 0, 0, 1), sentences=("GSV",))


def test_trajectory_csv_dead_reckons_rows_without_positions(tmp_path: Path) -> None:
    csv = tmp_path / "t.csv"
    csv.write_text(
        "# a straight drive north then east\nt_s,lat_deg,lon_deg,speed_mps,course_deg,quality,talker\n"
        "0,45.0,7.0,10,0,4,GN\n10,,,10,0,5,GP\n20,,,20,90,4,\n"
    )
    traj = load_trajectory(csv)
    assert traj.duration == 20
    m, _ = radii(45.0)
    p10 = traj.state(10.0)
    assert (p10.lat - 45.0) * math.pi / 180 * m == pytest.approx(100.0, rel=1e-9)  # 10 s at 10 m/s north
    assert p10.quality == 5 and p10.talker == "GP" and traj.state(9.99).quality == 4
    mid = traj.state(15.0)
    assert mid.speed_mps == pytest.approx(15.0) and mid.course_deg == pytest.approx(45.0)
    # integrating the state's speed reproduces the distance between states
    ts = [10 + 0.01 * k for k in range(1001)]
    states = [traj.state(t) for t in ts]
    dist = sum(0.01 * (a.speed_mps + b.speed_mps) / 2 for a, b in itertools.pairwise(states))
    assert dist == pytest.approx(150.0, rel=1e-6)
    for bad, message in [
        ("t_s,speed_mps,quality\n0,1,1\n", "course_deg missing"),
        ("t_s,lat_deg,lon_deg,speed_mps,course_deg,quality\n0,1,2,3,4,12\n", "quality 12"),
        ("t_s,lat_deg,lon_deg,speed_mps,course_deg,quality\n0,1,2,x,4,1\n", "data row 1"),
        ("t_s,speed_mps,course_deg,quality,color\n", "color unknown"),
    ]:
        csv.write_text(bad)
        with pytest.raises(ConfigError, match=message):
            load_trajectory(csv)


def test_default_trajectory_and_noise_per_fix_type() -> None:
    traj = Trajectory.default()
    assert math.isinf(traj.duration)
    a, b = traj.state(0.0), traj.state(100.0)
    m, n = radii(a.lat)
    north = math.radians(b.lat - a.lat) * m
    east = math.radians(b.lon - a.lon) * n * math.cos(math.radians(a.lat))
    assert math.hypot(north, east) == pytest.approx(1000.0, rel=1e-4) and math.degrees(
        math.atan2(east, north)
    ) == pytest.approx(60.0, abs=0.01)
    rng = random.Random(0)
    truth = TrajectoryPoint(0, 45.0, 7.0, 100.0, 10.0, 0.0, 4)
    for quality, sigma in [(4, 0.01), (5, 0.2), (1, 1.5)]:
        errs = [offset_m(truth, noisy_epoch(truth, T, quality, rng)) for _ in range(400)]
        rms = math.sqrt(sum(e * e for e in errs) / len(errs))
        assert rms == pytest.approx(sigma * math.sqrt(2), rel=0.15)
        assert noisy_epoch(truth, T, quality, rng).std_lat_m == pytest.approx(sigma)
    exact = noisy_epoch(truth, T, 4, rng, scale=0.0)
    assert (exact.lat, exact.lon, exact.speed_mps) == (45.0, 7.0, 10.0)
    assert offset(45.0, 7.0, 0.0, 0.0) == (45.0, 7.0)


def offset_m(truth: TrajectoryPoint, e: GnssEpoch) -> float:
    m, n = radii(truth.lat)
    east = math.radians(e.lon - truth.lon) * n * math.cos(math.radians(truth.lat))
    return math.hypot(math.radians(e.lat - truth.lat) * m, east)


def test_log_replay_splits_bursts_by_utc_time_and_keeps_every_byte() -> None:
    data = (
        b"# comment\n$GPHDT,,T*1B\r\n"
        + epoch_sentences(GnssEpoch(T, 1, 2, 3, 0, 0, 1), "GP")
        + b"\xb5\x62junk"
        + epoch_sentences(GnssEpoch(T + 10**9, 1, 2, 3, 0, 0, 1), "GP", ("VTG", "GGA"))
    )
    stripped = strip_comments(data)
    assert stripped == data[len(b"# comment\n") :]
    bursts = split_bursts(stripped)
    assert [b.tod_ns for b in bursts] == [T % (86_400 * 10**9), (T + 10**9) % (86_400 * 10**9)]
    assert b"".join(b"".join(b.data) for b in bursts) == stripped
    assert bursts[0].data[0] == b"$GPHDT,,T*1B\r\n"  # before the first time: the first burst
    vtg = epoch_sentences(GnssEpoch(T + 10**9, 1, 2, 3, 0, 0, 1), "GP", ("VTG",))
    assert bursts[0].data[-2:] == [b"\xb5\x62junk", vtg]
    assert split_bursts(b"$GPTXT,1*00\r\n") == [Burst(None, [b"$GPTXT,1*00\r\n"])]
    line = b"$GPHDT,,T*1B\r\n"
    bad = corrupt_checksum(line)
    assert bad != line and bad[:-4] == line[:-4] and bad.endswith(b"\r\n")
    assert corrupt_checksum(b"$GPHDT,,T\r\n") == b"$GPHDT,,T\r\n"
