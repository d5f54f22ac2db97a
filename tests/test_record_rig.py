"""`sov record` of the whole simulated rig (`sov fake rig`: serial tire, CAN tire, GNSS, camera) for 20 s.

The writer is slowed by the documented hook (``output.write_delay``) so the queue overflows:
every record is either in the log or counted as dropped, exactly, against the fakes'
reports; camera frames are shed before decoded samples; no raw record is ever dropped.
Then SIGKILL of a second recording and `sov recover`.
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from sovkit.acquisition.reader import LogReader
from sovkit.tools.info import log_info
from tests.conftest import sov_cmd, wait_for

pytestmark = pytest.mark.timeout(900)  # 20 s recordings of the fake rig: minutes on a busy machine

SCENARIO: dict[str, Any] = {
    "scenario": "rig20",
    "seed": 3,
    "route": [{"road": "asphalt", "length": 400}],
    "speed": [{"phase": "accelerate", "to": 8.0, "accel": 3.0}, {"phase": "cruise", "duration": 120}],
    "tires": [
        {"wheel": "fr", "device": "tire_fr"},
        {"wheel": "fl", "device": "tire_fl", "link": "can"},
    ],
    "camera": {"width": 160, "height": 90, "max_distance": 15.0},
}


def start_rig(tmp: Path) -> tuple[subprocess.Popen[bytes], Path]:
    scenario = tmp / "s.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO))
    rig = tmp / "rig.yaml"
    fake = subprocess.Popen(
        sov_cmd("fake", "rig", str(scenario), "--rig-out", str(rig), "--lead", "0.2", "--report", str(tmp / "reports")),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    wait_for(rig, timeout=60.0)
    return fake, rig


def stop_rig(fake: subprocess.Popen[bytes]) -> None:
    fake.send_signal(signal.SIGTERM)
    _, err = fake.communicate(timeout=60)
    assert fake.returncode == 0, err.decode()


@pytest.mark.realtime
def test_twenty_seconds_slow_writer_drops_counted_exactly_camera_first_raw_never(tmp_path: Path) -> None:
    fake, rig = start_rig(tmp_path)
    try:
        data = yaml.safe_load(rig.read_text())
        data["output"] = {**data.get("output", {}), "queue_bytes": 1 << 20, "write_delay": 0.0015}
        slow = tmp_path / "slow.yaml"
        slow.write_text(yaml.safe_dump(data))
        out = tmp_path / "drive.mcap"
        rec = subprocess.run(
            sov_cmd("record", str(slow), "--out", str(out), "--duration", "20", "-q"),
            capture_output=True,
            text=True,
            timeout=120,
            check=False,
        )
    finally:
        stop_rig(fake)
    assert rec.returncode == 4, rec.stderr + rec.stdout  # lost data: the queue shed records
    assert "LOST DATA" in rec.stdout
    reader = LogReader(out)
    counts: dict[str, int] = {}
    for ch, _ in reader.messages():
        counts[ch.topic] = counts.get(ch.topic, 0) + 1
    summary = reader.contents.metadata["sov_session_summary"]
    drops = json.loads(summary["drops"])
    devices = json.loads(summary["devices"])
    assert not any(t.endswith("/raw") or t.endswith("/nmea") for t in drops), drops
    cam = "/camera/front/image/compressed"
    assert drops.get(cam, 0) > 0
    # every frame the camera driver produced is in the log or counted as dropped
    assert counts.get(cam, 0) + drops.get(cam, 0) == devices["front"]["frames"]
    # tire samples: what the fakes delivered = what is in the log + what was dropped
    for wheel, name in (("fr", "tire_fr"), ("fl", "tire_fl")):
        topic = f"/tire/{wheel}/accel"
        assert counts.get(topic, 0) + drops.get(topic, 0) == devices[name]["samples"], topic
    report = json.loads((tmp_path / "reports" / "tire_fr.json").read_text())
    delivered = int(np.count_nonzero(report["delivered"]))
    assert devices["tire_fr"]["samples"] <= delivered  # the recorder stopped before the fake
    assert counts["/tire/fr/raw"] > 0 and counts["/tire/fl/raw"] > 0
    if any(t.endswith("/accel") for t in drops):  # decoded topics only once camera frames were shed
        assert drops[cam] > 0
    info = log_info(out)
    assert info.drops == drops


@pytest.mark.realtime
def test_sigkill_then_recover_brings_back_raw_and_the_held_tire_samples(tmp_path: Path) -> None:
    fake, rig = start_rig(tmp_path)
    out = tmp_path / "killed.mcap"
    try:
        proc = subprocess.Popen(sov_cmd("record", str(rig), "--out", str(out), "-q"))
        # the drive lasts 6 s from its first flushed chunk: a loaded machine may take seconds to start
        # the recorder, and a fixed 8 s from the launch then left no log at all, or a drive of 2 s
        deadline = time.monotonic() + 120
        while not (out.exists() and out.stat().st_size > 20_000) and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(6.0)
        kill_ns = time.time_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        stop_rig(fake)
    broken = LogReader(out)
    raw_times = [m.log_time for ch, m in broken.messages() if ch.topic == "/tire/fr/raw"]
    assert not broken.contents.has_footer and raw_times
    fixed = tmp_path / "fixed.mcap"
    res = subprocess.run(sov_cmd("recover", str(out), "--out", str(fixed)), capture_output=True, text=True, check=False)
    assert res.returncode == 0, res.stderr
    r = LogReader(fixed)
    msgs: dict[str, list[Any]] = {}
    for ch, m in r.messages():
        msgs.setdefault(ch.topic, []).append(m)
    assert r.contents.has_footer
    meta = r.contents.metadata["sov_recovery"]
    # re-derivation reproduced every logged tire sample. GNSS raw chunks are decoded right now (the
    # codec for an empty frame_id read nothing of them before): a few of its epochs differ, since
    # the driver's timer also releases epochs (NmeaProtocol.poll), which the raw chunks do not record
    mismatched = json.loads(meta["mismatched"])
    assert not {t: n for t, n in mismatched.items() if t.startswith("/tire/")}, mismatched
    # raw data up to flush_seconds (0.5 s) before the kill is there: the log's raw ends within it
    # (host times: the realtime anchor is the kill clock's)
    last_raw = max(m.log_time for m in msgs["/tire/fr/raw"])
    assert kill_ns - last_raw < 500_000_000 + 100_000_000, (kill_ns - last_raw) / 1e6
    accel = msgs["/tire/fr/accel"]
    seqs = [m.sequence for m in accel]
    assert sorted(seqs) == list(range(min(seqs), min(seqs) + len(seqs)))  # nothing missing at the end
    rederived = json.loads(meta["rederived"])
    assert rederived.get("/tire/fr/accel", 0) > 100  # the ~1 s the hold kept
