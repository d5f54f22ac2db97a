"""Across processes: `sov fake tire --can udp_multicast:...` (and socketcan on vcan where the kernel has it).

The udp_multicast groups are interface-local (ff01::/16) and the fake sends with hop limit 0,
so no datagram leaves this machine.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from sovkit.acquisition.reader import LogReader
from sovkit.tools.info import log_info
from tests.conftest import sov_cmd
from tests.test_tire_can_bus import RecorderThread, can_rig, check_against_truth, read_log, session_anchors


def udp_endpoint() -> tuple[str, int]:
    """A private interface-local group and port for one test."""
    r = random.Random(os.getpid() ^ id(object()))
    return f"ff01::5ac:{r.randrange(1, 0xFFFF):x}", r.randrange(40000, 60000)


class CanFake:
    """A `sov fake tire --can ...` subprocess and its report."""

    def __init__(self, args: list[str], report: Path) -> None:
        self.report = report
        self.proc = subprocess.Popen(
            sov_cmd("fake", "tire", "--report", str(report), *args),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )

    def wait(self, timeout: float = 60.0) -> dict[str, Any]:
        _, err = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, err.decode()
        return dict(json.loads(self.report.read_text()))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def fake_can(tmp_path: Path) -> Iterator[Any]:
    """Factory: `sov fake tire --can WHERE ...`; killed at teardown."""
    procs: list[CanFake] = []

    def start(where: str, *extra: str) -> CanFake:
        procs.append(CanFake(["--can", where, *extra], tmp_path / f"fake{len(procs)}.json"))
        return procs[-1]

    yield start
    for p in procs:
        p.kill()


@pytest.mark.realtime
def test_udp_multicast_fd_3200hz_across_processes(fake_can: Any, tmp_path: Path) -> None:
    group, port = udp_endpoint()
    out = tmp_path / "udp.mcap"
    rec = RecorderThread(
        can_rig(interface="udp_multicast", channel=group, fd=True, rate=3200.0, options={"port": port}), out
    )
    fake = fake_can(
        f"udp_multicast:{group}",
        "--can-option",
        f"port={port}",
        "--fd",
        "--rate",
        "3200",
        "--seconds",
        "2.5",
        "--jitter-ms",
        "2",
        "--drop-every",
        "37",
        "--unknown-every",
        "19",
        "--error-every",
        "53",
        "--bad-dlc-every",
        "71",
    )
    report = fake.wait()
    stats = rec.finish()
    log = read_log(out)
    # a datagram could be lost in the kernel under load: then it is counted like any lost frame
    assert check_against_truth(report, log, stats, session_anchors(log)) > 0.8 * 3200 * 2.5
    assert stats["unknown_id"] == report["unknown_frames"] > 0
    assert stats["error_frames"] == report["error_frames"] > 0
    assert stats["bad_dlc"] == len(report["frames_bad_dlc"]) > 0


@pytest.mark.realtime
def test_sov_record_and_sov_fake_end_to_end(fake_can: Any, tmp_path: Path) -> None:
    """Both commands as a user runs them; the log says what happened."""
    group, port = udp_endpoint()
    rig = tmp_path / "rig.yaml"
    rig.write_text(
        yaml.safe_dump(
            can_rig(wheel="fl", interface="udp_multicast", channel=group, rate=500.0, options={"port": port})
        )
    )
    out = tmp_path / "drive.mcap"
    record = subprocess.Popen(
        sov_cmd("record", str(rig), "--out", str(out), "--duration", "4", "--quiet"), stderr=subprocess.PIPE, text=True
    )
    fake = fake_can(f"udp_multicast:{group}", "--can-option", f"port={port}", "--seconds", "3", "--drop-every", "20")
    fake.wait()
    _, err = record.communicate(timeout=60)
    assert record.returncode == 3, err  # the fake drops every 20th frame: a degraded drive (exit code 3)
    info = log_info(out)
    accel = next(t for t in info.topics if t.topic == "/tire/fl/accel")
    raw = next(t for t in info.topics if t.topic == "/tire/fl/raw")
    assert accel.messages > 500 and raw.schema == "can_msgs/msg/Frame"
    device = info.devices["tire_fl"]
    assert device["samples_lost"] == accel.sequence_missing > 0  # the drops show as sequence gaps too
    assert int(device["frames"]) == raw.messages
    reader = LogReader(out)
    list(reader.messages(["/diagnostics"]))
    assert {a.name for a in reader.contents.attachments} == {"rig.yaml", "tire_fl/tire.dbc"}


@pytest.fixture
def vcan() -> Iterator[str]:
    """A vcan interface (created if the kernel allows), else skip with the reason."""
    if Path("/sys/class/net/vcan0").exists():
        yield "vcan0"
        return
    if shutil.which("ip") is None:
        pytest.skip("vcan: no `ip` command to create one")
    name = "sovvcan0"
    made = subprocess.run(["ip", "link", "add", "dev", name, "type", "vcan"], capture_output=True, text=True)
    if made.returncode != 0:
        pytest.skip(f"vcan unavailable here: `ip link add dev {name} type vcan` said: {made.stderr.strip()}")
    try:
        subprocess.run(["ip", "link", "set", name, "mtu", "72"], check=True)  # CAN FD
        subprocess.run(["ip", "link", "set", "up", name], check=True)
        yield name
    finally:
        subprocess.run(["ip", "link", "del", name], check=False)


@pytest.mark.realtime
def test_socketcan_vcan_fd_3200hz(vcan: str, fake_can: Any, tmp_path: Path) -> None:
    out = tmp_path / "vcan.mcap"
    rec = RecorderThread(can_rig(interface="socketcan", channel=vcan, fd=True, rate=3200.0), out)
    fake = fake_can(
        f"socketcan:{vcan}",
        "--fd",
        "--rate",
        "3200",
        "--seconds",
        "2.5",
        "--jitter-ms",
        "2",
        "--drop-every",
        "37",
        "--unknown-every",
        "19",
    )
    report = fake.wait()
    stats = rec.finish()
    log = read_log(out)
    assert check_against_truth(report, log, stats, session_anchors(log)) > 0.8 * 3200 * 2.5
    assert stats["unknown_id"] == report["unknown_frames"] > 0
