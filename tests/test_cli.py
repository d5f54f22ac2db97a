"""The `sov` command: help everywhere, exit codes, signals, power loss."""

from __future__ import annotations

import contextlib
import json
import os
import resource
import signal
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from sovkit.acquisition.reader import LogReader
from sovkit.timebase import now_ns
from sovkit.tools.cli import build_parser, main
from sovkit.tools.info import log_info
from tests.conftest import sov_cmd, tire_rig, tmpfs


def subcommands(parser: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    out = []
    for action in parser._actions:
        if action.__class__.__name__ == "_SubParsersAction":
            for name, sub in action.choices.items():
                out.append((*prefix, name))
                out += subcommands(sub, (*prefix, name))
    return out


@pytest.mark.parametrize("command", subcommands(build_parser()), ids=" ".join)
def test_every_command_has_help(command: tuple[str, ...], capsys: pytest.CaptureFixture[str]) -> None:
    """In-process (the entry point's own parser; one interpreter start per command cost ~1 s of CPU
    each); `sov --help` itself runs as a subprocess below."""
    with pytest.raises(SystemExit) as exit_:
        main([*command, "--help"])
    out = capsys.readouterr().out
    assert exit_.value.code == 0 and "usage: sov" in out and len(out) > 200


def test_the_entry_point_runs_as_a_program() -> None:
    proc = subprocess.run(sov_cmd("--help"), capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0 and "usage: sov" in proc.stdout and "demo" in proc.stdout


def run_sov(*args: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
    return subprocess.run(sov_cmd(*args), capture_output=True, text=True, timeout=timeout)


def test_bad_rig_is_one_line_and_exit_1(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text("rig: x\ndevices: {tire: {kind: tire-serial, port: /dev/null, wheel: fr, baud: fast}}\n")
    proc = run_sov("record", str(rig), "--out", str(tmp_path / "a.mcap"), "--duration", "1")
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        f"sov record: error: {rig}: devices.tire.baud: expected an integer, got 'fast'"
    ]


def gnss_with(ntrip: Any) -> dict[str, Any]:
    return {"kind": "nmea-serial", "port": "loop://", "ntrip": ntrip}


def test_missing_ntrip_password_env_refuses_to_start_in_one_line(tmp_path: Path) -> None:
    """Issue 30 item 8: the variable was found missing only inside the NTRIP thread; the drive recorded, exit 0."""
    rig = tmp_path / "rig.yaml"
    ntrip = {"caster": "127.0.0.1", "port": 9, "mountpoint": "M", "user": "me", "password_env": "SOV_NO_SUCH_VAR"}
    rig.write_text(yaml.safe_dump({"rig": "x", "devices": {"gnss": gnss_with(ntrip)}}))
    env = {k: v for k, v in os.environ.items() if k != "SOV_NO_SUCH_VAR"}
    args = sov_cmd("record", str(rig), "--out", str(tmp_path / "a.mcap"), "--duration", "1")
    proc = subprocess.run(args, capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 1, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "SOV_NO_SUCH_VAR" in lines[0] and "devices.gnss.ntrip.password_env" in lines[0], lines
    assert list(tmp_path.iterdir()) == [rig], "a log was created"


@pytest.mark.parametrize(
    "devices",
    [
        {"gnss": gnss_with("ntrip://me:hunter2@caster/MP")},
        [gnss_with({"caster": "c", "mountpoint": "M", "password": "hunter2"})],
        {"gnss": gnss_with({"caster": "c", "mountpoint": "ntrip://me:hunter2@c/M"})},
        {"gnss": gnss_with({"caster": "c", "mountpoint": "M", "port": "x", "password": "hunter2"})},
    ],
    ids=["ntrip-url", "devices-list", "mountpoint-url", "bad-port"],
)
def test_config_errors_never_print_a_password(tmp_path: Path, devices: Any) -> None:
    """Issue 30 item 8: a ConfigError printed the raw value, password and all."""
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump({"rig": "x", "devices": devices}))
    proc = run_sov("record", str(rig), "--out", str(tmp_path / "a.mcap"), "--duration", "1")
    assert proc.returncode == 1 and "sov record: error:" in proc.stderr
    assert "hunter2" not in proc.stderr and "hunter2" not in proc.stdout, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr


def test_unplugged_device_at_start_is_a_clear_error(tmp_path: Path) -> None:
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(tire_rig(tmp_path / "no-such-tty", 500)))
    proc = run_sov("record", str(rig), "--out", str(tmp_path / "a.mcap"), "--duration", "1")
    assert proc.returncode == 1
    assert "tire_fr: cannot open" in proc.stderr and "no-such-tty" in proc.stderr
    assert not (tmp_path / "a.mcap").exists()


@pytest.mark.realtime
def test_existing_log_is_not_overwritten(tmp_path: Path, fake_tire: Any) -> None:
    fake = fake_tire()  # until teardown: `sov record` can take over 3 s to start on a busy machine
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(tire_rig(fake.link, 500)))
    out = tmp_path / "drive.mcap"
    out.write_bytes(b"yesterday's drive")
    proc = run_sov("record", str(rig), "--out", str(out), "--duration", "1")
    assert proc.returncode == 1 and "exists already, not overwriting" in proc.stderr
    assert out.read_bytes() == b"yesterday's drive"


@pytest.mark.realtime
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_finishes_the_log_cleanly(tmp_path: Path, fake_tire: Any, sig: signal.Signals) -> None:
    fake = fake_tire("--seconds", "30")
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(tire_rig(fake.link, 500)))
    out = tmp_path / "drive.mcap"
    proc = subprocess.Popen(
        sov_cmd("record", str(rig), "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    # signal a running recorder, not one still importing (that took over 3 s on a busy machine)
    deadline = time.monotonic() + 20
    while not (out.exists() and out.stat().st_size > 0) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(2.0)
    proc.send_signal(sig)
    stdout, stderr = proc.communicate(timeout=20)
    assert proc.returncode == 0, stderr
    assert f"stopped by {sig.name}" in stdout
    info = log_info(out)
    assert info.complete
    accel = next(t for t in info.topics if t.topic == "/tire/fr/accel")
    assert accel.messages > 500  # held samples were flushed at the end, not dropped
    assert info.devices["tire_fr"]["samples"] == accel.messages


@pytest.mark.realtime
def test_power_loss_keeps_everything_up_to_the_last_flush(tmp_path: Path, fake_tire: Any) -> None:
    fake = fake_tire("--seconds", "30")
    rig = tmp_path / "rig.yaml"
    data = tire_rig(fake.link, 500)
    data["output"]["flush_seconds"] = 0.5
    rig.write_text(yaml.safe_dump(data))
    out = tmp_path / "drive.mcap"
    proc = subprocess.Popen(
        sov_cmd("record", str(rig), "--out", str(out)), stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    deadline = time.monotonic() + 20
    while not (out.exists() and out.stat().st_size > 20_000) and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(3.0)
    killed_at = now_ns()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(10)
    fake.proc.send_signal(signal.SIGTERM)
    report = fake.wait()
    reader = LogReader(out)
    msgs = [m for _, m in reader.messages(["/tire/fr/accel"])]
    assert not reader.contents.has_footer
    # everything measured before the kill minus the 2 s stamping hold and the 0.5 s flush period
    # (plus 0.3 s of scheduling margin) must be in the file
    true_ns = np.array(report["true_ns"])[np.array(report["delivered"])]
    must_have = int((true_ns < killed_at - 2_800_000_000).sum())
    assert must_have > 300
    assert len(msgs) >= must_have
    assert [m.sequence for m in msgs] == list(range(msgs[0].sequence, msgs[0].sequence + len(msgs)))
    proc2 = run_sov("info", str(out), "--json")
    assert proc2.returncode == 0
    info = json.loads(proc2.stdout)
    assert info["complete"] is False and info["devices"]["tire_fr"]["samples"]
    assert run_sov("info", "--strict", str(out)).returncode == 1


def test_info_on_a_non_mcap_file_is_a_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("hello")
    proc = run_sov("info", str(bad))
    assert proc.returncode == 1 and "not a readable MCAP log" in proc.stderr


# `sov demo` end to end: tests/test_extras.py (with only the demo extra importable)


def test_demo_refuses_a_directory_that_is_not_empty(tmp_path: Path) -> None:
    out = tmp_path / "demo"
    out.mkdir()
    (out / "old.txt").write_text("yesterday")
    again = run_sov("demo", "--out", str(out))
    assert again.returncode == 1 and "not overwriting" in again.stderr
    assert (out / "old.txt").read_text() == "yesterday"


def _limit_file_size(limit: int) -> None:
    resource.setrlimit(resource.RLIMIT_FSIZE, (limit, limit))


@pytest.mark.realtime
def test_file_size_limit_mid_drive_is_one_line_exit_4_and_a_readable_log(tmp_path: Path, fake_tire: Any) -> None:
    """`sov record` in a child with RLIMIT_FSIZE: writes fail with EFBIG (Python ignores SIGXFSZ)."""
    fake = fake_tire("--rate", "3200")
    rig = tmp_path / "rig.yaml"
    rig.write_text(yaml.safe_dump(tire_rig(fake.link, 3200)))
    out, limit = tmp_path / "drive.mcap", 400_000
    proc = subprocess.run(
        sov_cmd("record", str(rig), "--out", str(out), "--duration", "60", "-q"),
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
        preexec_fn=lambda: _limit_file_size(limit),
    )
    assert proc.returncode == 4, proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sov record: ") and "File too large" in lines[0], proc.stderr
    assert "LOST DATA" in proc.stdout and "stopped by write error" in proc.stdout
    reader = LogReader(out)
    n = sum(1 for ch, _ in reader.messages() if ch.topic == "/tire/fr/raw")
    assert n > 10 and not reader.contents.has_footer and out.stat().st_size <= limit
    fixed = tmp_path / "fixed.mcap"
    res = run_sov("recover", str(out), "--out", str(fixed))
    assert res.returncode == 0, res.stderr
    assert sum(1 for ch, _ in LogReader(fixed).messages() if ch.topic == "/tire/fr/raw") == n


@pytest.fixture
def small_fs(tmp_path: Path) -> Iterator[Path]:
    """A real 8 MiB tmpfs (needs CAP_SYS_ADMIN, e.g. root in a container); skipped otherwise."""
    with tmpfs(tmp_path / "fs", "8m", "; EFBIG covers it") as mnt:
        yield mnt


def fill_disk(path: Path) -> None:
    """Write zeros to ``path`` until its file system is full.

    Unbuffered, with the ENOSPC suppressed around the ``open`` too: a buffered file keeps
    the tail of a partial write in its buffer, and its ``close`` raises ENOSPC again
    (loaded stress pass 18: the test failed there, not in the recorder).
    """
    with contextlib.suppress(OSError), path.open("wb", buffering=0) as f:
        while True:
            f.write(b"\0" * 65536)


def test_fill_disk_fills_the_disk_whatever_is_already_used(small_fs: Path) -> None:
    """At every page offset of what is already used, the filler leaves the disk full and raises nothing."""
    page = os.statvfs(small_fs).f_frsize
    for used in range(0, 65536 + page, page):
        (small_fs / "used").write_bytes(b"x" * (60_000 + used))
        fill_disk(small_fs / "filler")
        assert os.statvfs(small_fs).f_bavail == 0, used
        (small_fs / "filler").unlink()
        (small_fs / "used").unlink()


@pytest.mark.realtime
def test_disk_full_on_a_real_file_system_is_exit_4_and_a_readable_log(
    tmp_path: Path, fake_tire: Any, small_fs: Path
) -> None:
    """Another writer fills the small disk at once, between two guard checks.

    Either the writer's next chunk gets ENOSPC (one line, the file cut back to its last whole
    chunk, ``sov recover`` makes it whole), or the guard reads the full disk first: what no
    longer fits is shed and the reserve file holds the room for the footer and the summary.
    Both lost data: exit 4.
    """
    fake = fake_tire("--rate", "3200")
    rig = tmp_path / "rig.yaml"
    data = tire_rig(fake.link, 3200)
    data["output"]["min_free_bytes"] = 0
    rig.write_text(yaml.safe_dump(data))
    out = small_fs / "drive.mcap"
    proc = subprocess.Popen(
        sov_cmd("record", str(rig), "--out", str(out), "--duration", "60", "-q"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 30
    while not (out.exists() and out.stat().st_size > 50_000) and time.monotonic() < deadline:
        time.sleep(0.05)
    fill_disk(small_fs / "filler")
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 4, stderr
    assert "LOST DATA" in stdout, stdout
    reader = LogReader(out)
    n = sum(1 for ch, _ in reader.messages() if ch.topic == "/tire/fr/raw")
    assert n > 10
    if "stopped by disk guard" in stdout:
        assert not stderr.strip(), stderr
        assert reader.contents.has_footer and "sov_session_summary" in reader.contents.metadata
        print("MARGIN disk_full branch=guard")
        return
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sov record: ") and "No space left" in lines[0], stderr
    assert "stopped by write error" in stdout and not reader.contents.has_footer, stdout
    print("MARGIN disk_full branch=write_error")
    (small_fs / "filler").unlink()
    fixed = tmp_path / "fixed.mcap"
    res = run_sov("recover", str(out), "--out", str(fixed))
    assert res.returncode == 0, res.stderr
    assert sum(1 for ch, _ in LogReader(fixed).messages() if ch.topic == "/tire/fr/raw") == n
