"""`sov info` health report: a clean, a degraded (faults injected by the fakes) and a truncated log."""

from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.recorder import Recorder
from sovkit.sim.fakes.gnss import FakeGnss, GnssFaults
from sovkit.sim.fakes.pty import PtyLink
from sovkit.sim.fakes.tire import FakeTire, TireFaults
from sovkit.tools.info import log_info
from tests.conftest import sov_cmd, wait_for


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A short `sov simulate` drive: no faults."""
    out = tmp_path_factory.mktemp("sim") / "clean.mcap"
    args = ["simulate", "-o", str(out), "-d", "6", "--width", "320", "--height", "240", "-q"]
    subprocess.run(sov_cmd(*args), check=True, timeout=120)
    return out


def streams(info: Any) -> dict[str, Any]:
    return {s.device: s for s in info.streams}


def test_clean_log_is_ok_and_rates_come_from_the_measured_times(sim_log: Path) -> None:
    info = log_info(sim_log)
    assert info.complete and info.verdict == "ok", info.reasons
    s = streams(info)
    assert {d: v.verdict for d, v in s.items()} == {"tire_fr": "ok", "gnss": "ok", "front": "ok"}
    topics = {t.topic: t for t in info.topics}
    # the simulated tire clock drifts by tens of ppm: 500 Hz within 0.1 %
    assert abs(topics["/tire/fr/accel"].rate_hz - 500) < 0.5
    assert abs(topics["/gnss/fix"].rate_hz - 20) < 0.05
    assert abs(topics["/camera/front/image/compressed"].rate_hz - 30) < 0.05
    assert s["gnss"].gnss is not None and s["gnss"].gnss.quality_share == {"rtk_fixed": 1.0}
    assert s["gnss"].clock.offset_ms is not None and abs(s["gnss"].clock.offset_ms) < 5
    assert "rig.yaml" in info.attachments
    proc = subprocess.run(sov_cmd("info", "--strict", "--json", str(sim_log)), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["verdict"] == "ok"


def test_truncated_log_is_read_to_the_cut_and_fails_strict(sim_log: Path, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    shutil.copy(sim_log, cut)
    with cut.open("r+b") as f:
        f.truncate(int(sim_log.stat().st_size * 0.6))
    info = log_info(cut)
    assert not info.complete and info.verdict == "degraded"
    assert info.reasons[0].startswith("log incomplete")
    accel = next(t for t in info.topics if t.topic == "/tire/fr/accel")
    assert 0 < accel.messages < 3000
    assert info.devices["tire_fr"]["samples"]  # counters from the last /diagnostics
    proc = subprocess.run(sov_cmd("info", "--strict", str(cut)), capture_output=True, text=True)
    assert proc.returncode == 1 and "INCOMPLETE" in proc.stdout


@pytest.mark.realtime
def test_degraded_rig_names_every_fault(tmp_path: Path) -> None:
    """Tire drops + CRC errors, GNSS bad checksums + unplugged 1.5 s, a tire that never sends."""
    tire = FakeTire(tmp_path / "tire", rate=500, faults=TireFaults(drop_every=20, corrupt_every=31))
    gnss = FakeGnss(tmp_path / "gnss", rate=10, faults=GnssFaults(bad_checksum_every=13, unplug_at=1.2, unplug_for=1.5))
    silent = PtyLink(tmp_path / "silent")
    silent.plug()
    threads = [threading.Thread(target=f.run, args=(5.0,), daemon=True) for f in (tire, gnss)]
    for th in threads:
        th.start()
    wait_for(tmp_path / "tire")
    wait_for(tmp_path / "gnss")
    rig = {
        "rig": "degraded",
        "output": {"flush_seconds": 0.5},
        "devices": {
            "tire_fr": {"kind": "tire-serial", "port": str(tmp_path / "tire"), "wheel": "fr", "rate": 500},
            "tire_fl": {"kind": "tire-serial", "port": str(tmp_path / "silent"), "wheel": "fl", "rate": 500},
            "gnss": {"kind": "nmea-serial", "port": str(tmp_path / "gnss"), "hold_seconds": 0.3},
        },
    }
    out = tmp_path / "degraded.mcap"
    recorder = Recorder(parse_rig(rig), out)
    done: list[Any] = []
    th = threading.Thread(target=lambda: done.append(recorder.run()))
    th.start()
    time.sleep(4.5)
    recorder.request_stop("test")
    th.join(20)
    for f in (tire, gnss):
        f.stop()
    silent.unplug()
    assert done
    info = log_info(out)
    s = streams(info)
    assert info.verdict == "missing"
    assert s["tire_fl"].verdict == "missing" and "no messages" in s["tire_fl"].reasons[0]
    fr = s["tire_fr"]
    assert fr.verdict == "degraded"
    assert fr.counters["crc_errors"] > 0 and fr.counters["samples_lost"] > 0
    assert any("sequence gaps" in r for r in fr.reasons)
    g = s["gnss"]
    assert g.verdict == "degraded" and g.counters["crc_errors"] > 0
    assert g.gnss is not None and any(o["reason"] == "no epochs" and o["seconds"] > 1.0 for o in g.gnss.outages)
    assert any("GNSS outages" in r for r in g.reasons)
    proc = subprocess.run(sov_cmd("info", "--strict", str(out)), capture_output=True, text=True)
    assert proc.returncode == 1 and "tire_fl (tire-serial, /tire/fl/accel): MISSING" in proc.stdout


def test_missing_file_is_one_line_error(tmp_path: Path) -> None:
    proc = subprocess.run(sov_cmd("info", str(tmp_path / "nope.mcap")), capture_output=True, text=True)
    assert proc.returncode == 1 and proc.stderr.strip().count("\n") == 0 and "no such log" in proc.stderr


def test_headers_only_reading_keeps_the_times_of_every_topic(sim_log: Path) -> None:
    from sovkit.alignment.mcap_fast import read_topics

    full = read_topics(sim_log)
    light = read_topics(sim_log, payload_topics=["/gnss/quality"])
    assert light.topics["/gnss/quality"].payloads() == full.topics["/gnss/quality"].payloads()
    for name, arr in full.topics.items():
        got = light.topics[name]
        assert (got.log_time == arr.log_time).all() and (got.publish_time == arr.publish_time).all()
        assert (got.sequence == arr.sequence).all()
        if name != "/gnss/quality":
            assert got.fixed is None and got.blobs is None
