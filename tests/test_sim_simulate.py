"""`sov simulate`: a real recording's topics, schemas and counters, plus a /sim/truth that checks them."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import build_drivers
from sovkit.drivers.tire.adxl375 import G0, LSB_G
from sovkit.schemas.imu import ImuCodec
from sovkit.schemas.registry import decoder, msgdef
from sovkit.sim.rig import sim_rig
from sovkit.sim.scenario import parse_scenario
from sovkit.sim.simulate import DEFAULT_T0_NS, Simulation
from sovkit.sim.truth import PERIOD_NS as TRUTH_PERIOD_NS
from sovkit.sim.truth import read_truth
from sovkit.tools.cli import main
from sovkit.tools.info import log_info
from tests.resim_data import resimulated

T0 = 1_750_000_000_123_000_000
SCENARIO: dict[str, Any] = {
    "scenario": "test-drive",
    "seed": 4,
    "route": [{"road": "asphalt", "length": 40}, {"road": "brick", "length": 40, "lighting": "night"}],
    "speed": [
        {"phase": "accelerate", "to": 8.0, "accel": 4.0},
        {"phase": "cruise", "duration": 5},
        {"phase": "stop", "duration": 1},
    ],
    "tires": [{"wheel": "fr", "clock": {"drift_ppm": 80, "counter_start_us": 4294967000, "reset_at": 4.0}}],
    "gnss": {"quality": [{"start": 2.0, "end": 3.0, "fix": "rtk-float"}, {"start": 5.0, "end": 5.5, "fix": "none"}]},
    "camera": {"width": 160, "height": 90, "max_distance": 15.0},
}


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """One simulated drive shared by the tests (about 9 s of drive)."""
    tmp = tmp_path_factory.mktemp("sim")
    path = tmp / "scenario.yaml"
    path.write_text(yaml.safe_dump(SCENARIO))
    out = tmp / "drive.mcap"
    assert main(["simulate", str(path), "--out", str(out), "--t0-ns", str(T0), "--quiet"]) == 0
    messages: dict[str, list[Any]] = {}
    reader = LogReader(out)
    schemas = {}
    for ch, msg in reader.messages():
        messages.setdefault(ch.topic, []).append(msg)
        schemas[ch.topic] = reader.contents.schemas[ch.schema_id]
    return {
        "path": out,
        "scenario": path,
        "messages": messages,
        "schemas": schemas,
        "contents": reader.contents,
        "truth": read_truth(out),
        "tmp": tmp,
    }


def test_topics_and_schemas_are_those_the_real_drivers_declare(drive: dict[str, Any]) -> None:
    sc = parse_scenario(SCENARIO)
    rig = parse_rig(sim_rig(sc, {}, str(drive["scenario"])))
    declared = {spec.topic: spec.schema_name for d in build_drivers(rig) for spec in d.describe()}
    declared["/diagnostics"] = "diagnostic_msgs/msg/DiagnosticArray"
    declared["/sim/truth"] = "sov_msgs/msg/SimTruth"
    got = {t: s.name for t, s in drive["schemas"].items()}
    assert got == declared
    for topic, schema in drive["schemas"].items():
        assert schema.encoding == "ros2msg" and schema.data.decode() == msgdef(schema.name), topic
    meta = drive["contents"].metadata
    assert meta["sov_session"]["rig"] == "sim-test-drive"
    assert json.loads(meta["sov_session"]["devices"])["front"]["device"] == f"sim:{drive['scenario'].name}"
    assert meta["sov_sim"]["t0_ns"] == str(T0)
    assert {a.name for a in drive["contents"].attachments} == {"rig.yaml", "scenario.yaml"}
    info = log_info(drive["path"])
    assert info.complete
    assert info.devices["front"]["frames"] == len(drive["messages"]["/camera/front/image/compressed"])


def test_tire_samples_decode_to_49_mg_steps_stamped_at_their_true_time(drive: dict[str, Any]) -> None:
    msgs = drive["messages"]["/tire/fr/accel"]
    stamps, accel = ImuCodec("tire_fr").decode([m.data for m in msgs])
    steps = accel / (LSB_G * G0)
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    truth = drive["truth"].devices["tire_fr"]
    seq = np.array([m.sequence for m in msgs])
    assert np.array_equal(np.sort(seq), truth.sequence)  # every sample has its truth, none is lost
    true_ns = truth.true_ns[np.searchsorted(truth.sequence, seq)]
    err = (stamps - true_ns) / 1e3  # µs
    # lower-envelope clock sync across a counter wrap and an MCU reboot; the simulated rig states the
    # link's fixed delay (0.3 ms + 0.5 ms of USB transfer, link_latency_us), so stamps sit on the truth;
    # while the 80 ppm drift is being learnt (first second of each clock segment) they are off by up
    # to 80 µs, then by a few µs
    assert abs(np.median(err)) < 50 and np.abs(err - np.median(err)).max() < 100
    settled = true_ns - T0 > 6.0e9
    assert np.ptp(err[settled]) < 5
    stats = log_info(drive["path"]).devices["tire_fr"]
    assert stats["resets"] == 1 and stats["crc_errors"] == 0 and stats["samples_lost"] == 0
    assert stats["clock_drift_ppm"] == pytest.approx(-80, abs=3)


def test_gnss_epochs_quality_and_positions_follow_the_truth(drive: dict[str, Any]) -> None:
    truth = drive["truth"]
    fix = decoder("sensor_msgs/msg/NavSatFix")
    fixes = [fix(m.data) for m in drive["messages"]["/gnss/fix"]]
    quality = decoder("sov_msgs/msg/GnssQuality")
    qualities = [quality(m.data) for m in drive["messages"]["/gnss/quality"]]
    utc = np.array([q.utc_ns for q in qualities])
    t = (utc - T0) / 1e9
    q = np.array([q.quality for q in qualities])
    outage = (t > 5.0) & (t < 5.5)
    assert set(q[(t > 2.05) & (t < 2.95)]) == {5} and set(q[((t < 1.95) | (t > 3.05)) & ~outage]) == {4}
    assert set(q[outage]) == {0} and outage.sum() == 10
    lat = np.array([f.latitude for f in fixes])
    assert np.all(np.isnan(lat[outage])) and {f.status.status for f, o in zip(fixes, outage, strict=True) if o} == {-1}
    true_lat = np.interp(utc, truth.stamp_ns, truth.latitude_deg)
    fixed = q == 4
    assert np.abs(lat - true_lat)[fixed].max() * 111_320 < 0.06  # RTK fixed: centimetres
    gt = drive["truth"].devices["gnss"]
    assert set(gt.true_ns.tolist()) >= set(utc.tolist())  # every epoch's UTC time is a truth epoch


def test_camera_frames_are_stamped_at_their_exposures(drive: dict[str, Any]) -> None:
    msgs = drive["messages"]["/camera/front/image/compressed"]
    truth = drive["truth"].devices["front"]
    assert 0 < len(truth.true_ns) - len(msgs) <= 1  # the last exposure arrives after the end
    assert [m.publish_time for m in msgs] == truth.true_ns[: len(msgs)].tolist()
    assert [m.sequence for m in msgs] == truth.sequence[: len(msgs)].tolist()
    gaps = np.diff(truth.true_ns)
    assert np.all(np.abs(gaps - 1e9 / 30) <= 1)
    lag = np.array([m.log_time - m.publish_time for m in msgs]) / 1e6
    assert lag.min() >= 30 and lag.max() <= 33 + 1e-6  # the configured transfer latency


def test_truth_is_dense_monotone_and_labels_the_road(drive: dict[str, Any]) -> None:
    truth = drive["truth"]
    assert np.all(np.diff(truth.stamp_ns) == 10_000_000) and truth.stamp_ns[0] == T0
    assert np.all(np.diff(truth.distance_m) >= 0)
    s_end = truth.distance_m[-1]
    assert s_end == pytest.approx(8.0**2 / 8 + 8.0 * 5 + 8.0**2 / (2 * 2.5), abs=0.05)
    road = np.array(truth.road_type)
    assert set(road[truth.distance_m < 39]) == {"asphalt"} and set(road[truth.distance_m > 41]) == {"brick"}
    light = np.array(truth.lighting)
    assert set(light[truth.distance_m > 41]) == {"night"}
    tire = truth.devices["tire_fr"]
    assert tire.distance_m == pytest.approx(truth.distance_at(tire.true_ns), abs=1e-3)


def test_duration_cuts_or_repeats_and_logs_are_never_overwritten(
    drive: dict[str, Any], capsys: pytest.CaptureFixture[str]
) -> None:
    tmp, scenario = drive["tmp"], str(drive["scenario"])
    longer = tmp / "long.mcap"
    assert main(["simulate", scenario, "--out", str(longer), "--duration", "20", "--t0-ns", str(T0), "-q"]) == 0
    truth = read_truth(longer)
    lap = drive["truth"].distance_m[-1]
    assert truth.distance_m[-1] > 1.5 * lap  # the speed profile ran again
    assert truth.stamp_ns[-1] == T0 + 20_000_000_000
    capsys.readouterr()
    assert main(["simulate", scenario, "--out", str(longer), "--duration", "1"]) == 1
    assert "exists already, not overwriting" in capsys.readouterr().err
    bad = tmp / "bad.yaml"
    bad.write_text(yaml.safe_dump({**SCENARIO, "speed": [{"phase": "cruise"}]}))
    assert main(["simulate", str(bad), "--out", str(tmp / "x.mcap")]) == 1
    err = capsys.readouterr().err
    assert "speed[0]" in err and len(err.strip().splitlines()) == 1
    assert not (tmp / "x.mcap").exists()


def test_default_scenario_when_none_is_given(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "d.mcap"
    assert main(["simulate", "--out", str(out), "--duration", "1.5", "--width", "64", "--height", "36"]) == 0
    assert "campus-loop" in capsys.readouterr().out
    info = log_info(out)
    assert info.session["rig"] == "sim-campus-loop"
    assert {t.topic for t in info.topics} >= {"/tire/fr/accel", "/gnss/fix", "/camera/front/image/compressed"}


def _metadata(path: Path) -> dict[str, dict[str, str]]:
    reader = LogReader(path)
    for _ in reader.messages([]):  # reads every record, keeps no message
        pass
    return reader.contents.metadata


def test_a_scenario_simulated_again_gives_the_same_log_and_keeps_its_splits(
    tmp_path_factory: pytest.TempPathFactory, tmp_path: Path
) -> None:
    """Issue 32 item 5: by default the start time is fixed, not the wall clock; ``--t0-ns now`` stamps it."""
    root = resimulated(tmp_path_factory)  # one scenario, two folders, simulated twice with the defaults
    a, b = (root / run / "drive.mcap" for run in "ab")
    assert a.read_bytes() == b.read_bytes()  # GNSS epoch grid, chunks, metadata, header: every byte
    ta, tb = (pq.read_table(root / run / "ds" / "index.parquet") for run in "ab")
    splits = ta.column("split").to_pylist()
    assert ta.num_rows > 10 and len(set(splits) - {"excluded"}) >= 2
    assert splits == tb.column("split").to_pylist()
    assert ta.column("source_sha256").to_pylist() == tb.column("source_sha256").to_pylist()
    meta = _metadata(a)
    assert meta["sov_sim"]["t0_ns"] == str(DEFAULT_T0_NS) and meta["sov_session"]["host"] == "simulated"
    before = time.time_ns()
    now = tmp_path / "now.mcap"
    scenario = str(root / "a" / "resim.yaml")
    assert main(["simulate", scenario, "--out", str(now), "--duration", "1", "--t0-ns", "now", "-q"]) == 0
    t0 = int(_metadata(now)["sov_sim"]["t0_ns"])
    assert before - 1_000_000 <= t0 <= time.time_ns()


def test_truth_blocks_give_the_same_messages_as_single_intervals(tmp_path: Path) -> None:
    """/sim/truth is computed a block of intervals at a time: the block size changes no byte, and every
    measurement sits in the interval that holds its true time."""
    sim = Simulation(parse_scenario(SCENARIO), tmp_path / "unused.mcap", duration=3.0, t0_ns=T0)
    one_by_one = [r for k in range(250) for r in sim.truth.records(k, 1)]
    blocks = [*sim.truth.records(0, 7), *sim.truth.records(7, 93), *sim.truth.records(100, 150)]
    assert [tuple(r) for r in blocks] == [tuple(r) for r in one_by_one]
    decode = decoder("sov_msgs/msg/SimTruth")
    counts: dict[str, int] = {}
    for rec in blocks:
        for smp in decode(rec.data).samples:
            assert all(rec.log_time <= t < rec.log_time + TRUTH_PERIOD_NS for t in smp.true_ns), smp.device
            counts[smp.device] = counts.get(smp.device, 0) + len(smp.true_ns)
    tire = SCENARIO.get("tires", [{}])[0]
    assert counts["tire_fr"] == pytest.approx(2.5 * tire.get("rate", 500.0), abs=1)  # 2.5 s of samples, none twice
    assert counts["gnss"] == 50 and counts["front"] == pytest.approx(2.5 * 30, abs=1)
