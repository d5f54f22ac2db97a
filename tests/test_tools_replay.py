"""`sov replay`: a simulated drive replayed through ptys and the fake camera, recorded again."""

from __future__ import annotations

import subprocess
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sovkit.acquisition.config import load_rig
from sovkit.acquisition.recorder import Recorder
from sovkit.alignment.mcap_fast import FastLog, read_topics
from sovkit.schemas.imu import ImuCodec
from sovkit.schemas.raw import RawChunkCodec
from sovkit.schemas.registry import decoder
from sovkit.tools.replay import Replay, _frame_id
from tests.conftest import ROOT, sov_cmd, wait_for

# Stamps of the re-recorded drive equal the original ones up to one constant shift (the two
# timelines) plus the clock model's error on the replayed receive times. Measured here on a
# shared 2-core machine: tire within 0.08 ms, GNSS within 0.3 ms; the bound leaves margin for load.
STAMP_TOLERANCE_NS = 2_000_000


@pytest.fixture(scope="module")
def drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("replay") / "drive.mcap"
    args = ["simulate", "-o", str(out), "-d", "4", "--width", "320", "--height", "240", "-q"]
    subprocess.run(sov_cmd(*args), check=True, timeout=120)
    return out


def raw_bytes(log: FastLog, topic: str) -> bytes:
    payloads = log.topics[topic].payloads()
    codec = RawChunkCodec(_frame_id(payloads))
    return b"".join(codec.decode(p)[1] for p in payloads)


def shift_residual(a: np.ndarray, b: np.ndarray) -> float:
    d = b.astype(np.int64) - a.astype(np.int64)
    return float(np.abs(d - np.median(d)).max())


def record_replay(replay: Replay, rig_path: Path, out: Path) -> None:
    rig, text = load_rig(rig_path)
    recorder = Recorder(rig, out, rig_text=text)
    done: list[Any] = []
    th = threading.Thread(target=lambda: done.append(recorder.run()))
    th.start()
    assert replay.wait(60)
    time.sleep(0.3)
    recorder.request_stop("test")
    th.join(20)
    assert done


@pytest.mark.realtime
def test_replayed_drive_records_byte_identical_raw_and_equal_decoded(drive: Path, tmp_path: Path) -> None:
    replay = Replay(drive, tmp_path / "links", tail_s=1.5)
    replay.start()
    rig_path = replay.write_rig(tmp_path / "rig.yaml")
    out = tmp_path / "again.mcap"
    record_replay(replay, rig_path, out)
    a, b = read_topics(drive), read_topics(out)
    for topic in ("/tire/fr/raw", "/gnss/raw"):
        assert raw_bytes(a, topic) == raw_bytes(b, topic), topic  # chunking differs, bytes do not
    image = decoder("sensor_msgs/msg/CompressedImage")
    jpegs = [[bytes(image(p).data) for p in log.topics["/camera/front/image/compressed"].payloads()] for log in (a, b)]
    assert jpegs[0] == jpegs[1] and len(jpegs[0]) == 119

    codec = ImuCodec("tire_fr")
    sa, va = codec.decode(a.topics["/tire/fr/accel"].payloads())
    sb, vb = codec.decode(b.topics["/tire/fr/accel"].payloads())
    assert len(sa) == len(sb) == 2000
    np.testing.assert_array_equal(va, vb)
    assert (a.topics["/tire/fr/accel"].sequence == b.topics["/tire/fr/accel"].sequence).all()
    assert shift_residual(sa, sb) < STAMP_TOLERANCE_NS

    fix = decoder("sensor_msgs/msg/NavSatFix")
    fa = [fix(p) for p in a.topics["/gnss/fix"].payloads()]
    fb = [fix(p) for p in b.topics["/gnss/fix"].payloads()]
    assert [(m.latitude, m.longitude, m.altitude) for m in fa] == [(m.latitude, m.longitude, m.altitude) for m in fb]
    assert shift_residual(a.topics["/gnss/fix"].publish_time, b.topics["/gnss/fix"].publish_time) < STAMP_TOLERANCE_NS


@pytest.mark.realtime
def test_canoe_log_replays_through_a_virtual_bus(tmp_path: Path) -> None:
    import can

    replay = Replay(ROOT / "tests/data/can/logfile.asc", tmp_path / "links", can="virtual:replay-test", speed=50)
    bus = can.Bus(interface="virtual", channel="replay-test", receive_own_messages=False)
    try:
        replay.start()
        assert replay.wait(20)
        got = []
        while (m := bus.recv(0.0)) is not None:
            got.append((m.arbitration_id, bytes(m.data)))
    finally:
        bus.shutdown()
    sent = [(m.arbitration_id, bytes(m.data)) for _, m in replay.targets[0].events]
    assert got == sent and len(sent) > 5
    assert replay.rig["devices"]["tire_can"]["interface"] == "virtual"


@pytest.mark.realtime
def test_cli_replays_a_gpsd_nmea_log_and_writes_a_loadable_rig(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    log = ROOT / "tests/data/nmea/nmea-rtk.log"
    proc = subprocess.Popen(
        sov_cmd("replay", str(log), "--rig-out", str(rig), "--speed", "20"),
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    try:
        wait_for(rig)
        config, _ = load_rig(rig)
        port = Path(config.devices["gnss"].port)
        wait_for(port)
        import serial

        with serial.serial_for_url(str(port), timeout=0.5) as s:
            data = b""
            deadline = time.monotonic() + 15
            while time.monotonic() < deadline and b"GGA" not in data:
                data += s.read(4096)
        assert b"$" in data and b"GGA" in data
    finally:
        proc.terminate()
        proc.communicate(timeout=10)


def test_bad_input_is_one_line_error(tmp_path: Path) -> None:
    bad = tmp_path / "x.bin"
    bad.write_bytes(b"\0" * 10)
    proc = subprocess.run(
        sov_cmd("replay", str(bad), "--rig-out", str(tmp_path / "r.yaml")), capture_output=True, text=True
    )
    assert proc.returncode == 1 and "cannot replay" in proc.stderr and proc.stderr.count("\n") == 1
