"""The two ways to run a scenario agree: `sov record` of `sov fake rig` (real time, ptys) vs `sov simulate`.

Same topics, same schemas, and the same streams within noise: the tire's centripetal level and its
gravity phase (which needs the wheel angle, i.e. distance, at the right time), GNSS speed and
position, and the very same camera images at the same exposure times.
"""

from __future__ import annotations

import io
import itertools
import signal
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from PIL import Image

from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.summary import PROBLEMS
from sovkit.schemas.imu import ImuCodec
from sovkit.schemas.registry import decoder
from sovkit.sim.scenario import load_scenario
from sovkit.tools.cli import main
from sovkit.tools.info import log_info
from tests.conftest import sov_cmd, wait_for

SCENARIO: dict[str, Any] = {
    "scenario": "hil",
    "seed": 9,
    "route": [{"road": "asphalt", "length": 30}, {"road": "gravel", "length": 60}],
    "speed": [{"phase": "accelerate", "to": 7.0, "accel": 3.5}, {"phase": "cruise", "duration": 60}],
    "gnss": {"quality": [{"start": 3.0, "end": 4.0, "fix": "rtk-float"}]},
    "tires": [
        {"wheel": "fr", "device": "tire_fr"},  # serial (frame-v1 on a pty) and CAN (fake slcan adapter)
        {"wheel": "fl", "device": "tire_fl", "link": "can", "clock": {"drift_ppm": -25.0}},
    ],
    "camera": {"width": 160, "height": 90, "max_distance": 15.0},
}
RECORD_S = 4.0


def read(path: Path) -> dict[str, Any]:
    reader = LogReader(path)
    out: dict[str, Any] = {"msgs": {}, "schemas": {}}
    for ch, msg in reader.messages():
        out["msgs"].setdefault(ch.topic, []).append(msg)
        schema = reader.contents.schemas[ch.schema_id]
        out["schemas"][ch.topic] = (schema.name, schema.data)
    return out


def tire(log: dict[str, Any], wheel: str = "fr") -> tuple[np.ndarray, np.ndarray]:
    return ImuCodec(f"tire_{wheel}").decode([m.data for m in log["msgs"][f"/tire/{wheel}/accel"]])


def smooth(x: np.ndarray, n: int) -> np.ndarray:
    return np.convolve(x, np.ones(n) / n, mode="same")


def _only_camera_frames_dropped(log: Path) -> None:
    """Every device but the camera complete; the camera's losses counted as dropped frames.

    The fake camera renders its frames inside the recorder's process, on the recorder's CPU (the
    road surface and first textures are built when the recorder opens it, before the clock starts;
    built in the frame loop, it began 1-4 s late under load: 9 frames of 120): a stall of the
    process longer than its queue of BUFFERS frames (seen: 280 ms on a loaded 2-core machine) or
    a CPU too busy to render 30 fps (19 frames kept, 17 dropped in 4 s with a CPU-bound process
    and another real-time test beside it) loses frames, counted as a real camera's would be. The
    tires and the receiver, whose fakes run in another process behind ptys and an slcan adapter,
    must have lost nothing.
    """
    devices = log_info(log).devices
    for name, stats in devices.items():
        problems = {k: stats[k] for k in PROBLEMS if int(stats.get(k, 0) or 0)}
        if name == "front":
            assert set(problems) == {"frames_dropped"} and stats["rejected"] == 0, problems
            assert stats["frames"] >= 8, stats  # enough to compare images; a dead camera fails
        elif name != "recorder":
            assert not problems and not stats.get("failure"), (name, problems)


@pytest.fixture(scope="module")
def both(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    tmp = tmp_path_factory.mktemp("rig")
    scenario = tmp / "hil.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO))
    rig = tmp / "rig.yaml"
    fake = subprocess.Popen(
        sov_cmd("fake", "rig", str(scenario), "--rig-out", str(rig), "--lead", "0.2", "--seconds", "60"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        wait_for(rig, timeout=30.0)
        recorded = tmp / "recorded.mcap"
        rec = subprocess.run(
            sov_cmd("record", str(rig), "--out", str(recorded), "--duration", str(RECORD_S), "-q"),
            capture_output=True,
            timeout=90,
            check=False,
        )
        assert rec.returncode in (0, 3), rec.stderr.decode()
        if rec.returncode == 3:  # degraded: only the fake camera may have been starved of CPU
            _only_camera_frames_dropped(recorded)
    finally:
        fake.send_signal(signal.SIGTERM)
        _, err = fake.communicate(timeout=30)
    assert fake.returncode == 0, err.decode()
    pinned, _ = load_scenario(tmp / "rig-links" / "scenario.yaml")
    assert pinned.t0_ns is not None
    rec_log = read(recorded)
    last = max(m.log_time for ms in rec_log["msgs"].values() for m in ms)
    simulated = tmp / "simulated.mcap"
    drive_s = (last - pinned.t0_ns) / 1e9 + 1.5
    assert (
        main(
            [
                "simulate",
                str(scenario),
                "--out",
                str(simulated),
                "--t0-ns",
                str(pinned.t0_ns),
                "--duration",
                f"{drive_s:.3f}",
                "-q",
            ]
        )
        == 0
    )
    return {"rec": rec_log, "sim": read(simulated), "t0": pinned.t0_ns, "rec_path": recorded}


@pytest.mark.realtime
def test_same_topics_and_schemas(both: dict[str, Any]) -> None:
    rec, sim = both["rec"]["schemas"], both["sim"]["schemas"]
    assert set(sim) - set(rec) == {"/sim/truth"}
    # the recorder also opens /sov/labels for the operator's keypresses (the simulator's road
    # types are in /sim/truth)
    assert set(rec) - {"/sov/labels"} <= set(sim)
    rec = {t: s for t, s in rec.items() if t != "/sov/labels"}
    for topic, schema in rec.items():
        assert sim[topic] == schema, topic  # name and the full ros2msg text
    stats = log_info(both["rec_path"]).devices
    assert stats["tire_fr"]["crc_errors"] == 0 and stats["gnss"]["crc_errors"] == 0
    assert stats["tire_fl"]["decode_errors"] == 0 and stats["tire_fl"]["bad_dlc"] == 0
    assert stats["front"]["frames"] > 30  # the camera renders in the recorder: it starts after its first tiles


@pytest.mark.realtime
@pytest.mark.parametrize("wheel", ["fr", "fl"])
def test_same_tire_signal(both: dict[str, Any], wheel: str) -> None:
    (rs, ra), (ss, sa) = tire(both["rec"], wheel), tire(both["sim"], wheel)
    assert len(rs) > 0.7 * 500 * RECORD_S
    lo, hi = rs[0] + 200_000_000, rs[-1] - 200_000_000
    win = (rs > lo) & (rs < hi)
    edges = np.arange(lo, hi, 500_000_000)
    for a, b in itertools.pairwise(edges):
        r = ra[(rs >= a) & (rs < b), 0].mean()
        s = sa[(ss >= a) & (ss < b), 0].mean()
        assert r == pytest.approx(s, rel=0.02, abs=1.0)
    # gravity turning with the wheel (1 g at ~3.7 Hz), seen through a 50 ms average that removes the patch:
    # the two agree only if both put the wheel at the same angle at the same host time
    rt = smooth(ra[:, 1], 25)[win]
    st = np.interp(rs[win], ss, smooth(sa[:, 1], 25))
    corr, rms = np.corrcoef(rt, st)[0, 1], np.sqrt(np.mean((rt - st) ** 2))
    print(f"MARGIN sim_rig_tire[{wheel}] corr_x1000={corr * 1000:.0f}/950 rms_cm_s2={rms * 100:.0f}/{0.2 * 981:.0f}")
    assert corr > 0.95
    assert rms < 0.2 * 9.81


@pytest.mark.realtime
def test_same_gnss_speed_and_position(both: dict[str, Any]) -> None:
    vel = decoder("geometry_msgs/msg/TwistWithCovarianceStamped")
    fix = decoder("sensor_msgs/msg/NavSatFix")

    def series(log: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        v = [(m.publish_time, vel(m.data).twist.twist.linear) for m in log["msgs"]["/gnss/velocity"]]
        f = [(m.publish_time, fix(m.data)) for m in log["msgs"]["/gnss/fix"]]
        t = np.array([a for a, _ in v])
        speed = np.array([np.hypot(b.x, b.y) for _, b in v])
        tf = np.array([a for a, _ in f])
        latlon = np.array([(b.latitude, b.longitude) for _, b in f])
        return t, speed, tf, latlon

    rt, rv, rtf, rp = series(both["rec"])
    st, sv, stf, sp = series(both["sim"])
    assert len(rt) > 0.7 * 20 * RECORD_S
    assert np.median(np.abs(rv - np.interp(rt, st, sv))) < 0.1
    fixed = np.abs((rtf - both["t0"]) / 1e9 - 3.5) > 0.6  # outside the float stretch (and its edges)
    d_lat = (rp[:, 0] - np.interp(rtf, stf, sp[:, 0])) * 111_320
    d_lon = (rp[:, 1] - np.interp(rtf, stf, sp[:, 1])) * 111_320 * np.cos(np.radians(rp[0, 0]))
    assert np.median(np.hypot(d_lat, d_lon)[fixed]) < 0.3  # RTK noise of both plus 7 m/s x stamp offsets


@pytest.mark.realtime
def test_same_camera_images_at_the_same_exposures(both: dict[str, Any]) -> None:
    sim = {m.publish_time: m for m in both["sim"]["msgs"]["/camera/front/image/compressed"]}
    rec = both["rec"]["msgs"]["/camera/front/image/compressed"]
    matched = [(m, sim[m.publish_time]) for m in rec if m.publish_time in sim]
    assert len(matched) == len(rec)  # every recorded exposure is one of the simulator's
    image = decoder("sensor_msgs/msg/CompressedImage")
    for r, s in matched[:: max(1, len(matched) // 8)]:
        a = np.asarray(Image.open(io.BytesIO(bytes(image(r.data).data))).convert("L"), dtype=np.float64)
        b = np.asarray(Image.open(io.BytesIO(bytes(image(s.data).data))).convert("L"), dtype=np.float64)
        assert a.shape == (90, 160) and a.std() > 5
        assert np.abs(a - b).mean() < 1.0
    assert all(r.data == s.data for r, s in matched)  # by day the renderer is deterministic: the same JPEG


def test_fake_rig_refuses_a_bad_scenario_in_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["fake", "rig", str(tmp_path / "missing.yaml"), "--rig-out", str(tmp_path / "rig.yaml")]) == 1
    err = capsys.readouterr().err.strip()
    assert "cannot read scenario file" in err and len(err.splitlines()) == 1
    bad = tmp_path / "bad.yaml"
    bad.write_text(yaml.safe_dump({**SCENARIO, "tires": [{"wheel": "fl", "link": "radio"}]}))
    assert main(["fake", "rig", str(bad), "--rig-out", str(tmp_path / "rig.yaml")]) == 1
    assert "tires[0].link" in capsys.readouterr().err
    assert not (tmp_path / "rig.yaml").exists()


def test_label_changes_are_where_the_route_changes_road(tmp_path: Path) -> None:
    """The labels the demo gives its recording (as an operator would) are the simulator's own: the
    road type of the segment under the reference point, changing where the route changes."""
    from sovkit.sim.fakes.rig import FakeRig
    from sovkit.sim.scenario import packaged_scenario
    from sovkit.sim.world.vehicle import SpeedProfile

    t0 = 1_797_000_000_000_000_000
    rig = FakeRig(packaged_scenario(), tmp_path / "rig.yaml", link_dir=tmp_path / "links", t0_ns=t0)
    scenario, _ = load_scenario(packaged_scenario())
    changes = rig.label_changes(t0 + 200 * 1_000_000_000)
    roads = [(s.road, s.lighting) for s in scenario.route]
    assert [(r, li) for _, r, li in changes] == roads[: len(changes)] and len(changes) >= 5
    assert changes[0][0] == t0
    profile, ends = SpeedProfile(scenario.speed), np.cumsum([s.length for s in scenario.route])
    for (t, _, _), end in zip(changes[1:], ends, strict=False):
        s = float(profile.distance((t - t0) / 1e9))
        assert end - 0.2 < s <= end + 0.2, (s, end)  # to the 10 ms grid at <= 12 m/s
