"""End to end through a real pty: FakeGnss -> NmeaSerialDriver -> Recorder -> MCAP."""

from __future__ import annotations

import functools
import math
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import Recorder
from sovkit.errors import DeviceError
from sovkit.schemas.registry import decoder
from sovkit.sim.fakes.gnss import FakeGnss, GnssFaults
from sovkit.sim.world.nmea import load_trajectory
from sovkit.tools.info import log_info
from tests.conftest import FakeProcess

TRANSITIONS = """# t_s, speed, course, fix quality: RTK fixed -> float -> none -> fixed
t_s,lat_deg,lon_deg,alt_m,speed_mps,course_deg,quality,satellites,hdop
0,31.2304,121.4737,10.0,10.0,90.0,4,24,0.5
1.0,,,,12.0,90.0,5,22,0.7
1.8,,,,12.0,90.0,0,0,
2.4,,,,10.0,80.0,4,25,0.5
"""


def gnss_rig(port: Path, **device: Any) -> dict[str, Any]:
    return {
        "rig": "gnss-test",
        "output": {"flush_seconds": 0.5},
        "devices": {"gnss": {"kind": "nmea-serial", "port": str(port), **device}},
    }


def record_with(fake: FakeGnss, seconds: float, rig: dict[str, Any], out: Path) -> tuple[Any, Recorder]:
    reports: list[Any] = []
    thread = threading.Thread(target=lambda: reports.append(fake.run(seconds)))
    thread.start()
    while not fake.pty.link.exists():
        time.sleep(0.002)
    recorder = Recorder(parse_rig(rig), out)
    results: list[Any] = []
    rec = threading.Thread(target=lambda: results.append(recorder.run()))
    rec.start()
    thread.join(seconds + 20)
    time.sleep(0.2)
    recorder.request_stop("test")
    rec.join(20)
    assert results, "recorder did not finish"
    return reports[0], recorder


def read(out: Path, topic: str, schema: str) -> list[tuple[Any, Any]]:
    dec = decoder(schema)
    return [(m, dec(m.data)) for _, m in LogReader(out).messages([topic])]


@pytest.mark.realtime
def test_transitions_and_faults_through_a_pty_every_epoch_exact_and_stamped(tmp_path: Path) -> None:
    csv = tmp_path / "drive.csv"
    csv.write_text(TRANSITIONS)
    fake = FakeGnss(
        tmp_path / "gnss",
        rate=10.0,
        trajectory=load_trajectory(csv),
        latency_ms=20.0,
        jitter_ms=3.0,
        faults=GnssFaults(bad_checksum_every=13, truncate_every=7, garbage_every=5),
        seed=2,
    )
    out = tmp_path / "drive.mcap"
    report, recorder = record_with(fake, 3.2, gnss_rig(fake.pty.link, output_latency_ms=20.0), out)
    sent = [e for e in report.epochs if e["delivered"]]
    assert len(sent) >= 25

    fixes = read(out, "/gnss/fix", "sensor_msgs/msg/NavSatFix")
    quals = [q for _, q in read(out, "/gnss/quality", "sov_msgs/msg/GnssQuality")]
    by_utc = {q.utc_ns: (m, f, q) for (m, f), q in zip(fixes, quals, strict=True)}
    # an epoch is lost only when a fault took its GGA and RMC (and GST/ZDA) away
    assert len(by_utc) >= len(sent) - sum(1 for e in sent if e["corrupted"] or e["truncated"])
    qualities_seen = []
    for e in sent:
        if e["utc_ns"] not in by_utc:
            assert e["corrupted"] or e["truncated"]
            continue
        _, fix, q = by_utc[e["utc_ns"]]
        if not (e["corrupted"] or e["truncated"]):
            assert q.quality == e["quality"]
        qualities_seen.append(q.quality)
        if q.quality > 0:
            assert abs(fix.latitude - e["lat"]) < 2e-9 and abs(fix.longitude - e["lon"]) < 2e-9
        else:
            assert fix.status.status == -1
    assert [q for i, q in enumerate(qualities_seen) if i == 0 or q != qualities_seen[i - 1]] == [4, 5, 0, 4]

    # counters: exactly the injected faults that reached the port
    stats = recorder.drivers[0].stats()
    assert stats["crc_errors"] == sum(len(e["corrupted"]) for e in sent) > 0
    assert stats["rejected"] == sum(len(e["truncated"]) for e in sent) > 0
    # garbage right after a cut sentence continues that sentence (no line end between them)
    after_cut = {e["k"] + 1 for e in sent if e["truncated"]}
    assert stats["garbage_bytes"] == sum(e["garbage_bytes"] for e in sent if e["k"] not in after_cut) > 0
    bad = [s for _, s in read(out, "/gnss/nmea", "nmea_msgs/msg/Sentence") if s.header.frame_id != "gnss"]
    assert len(bad) == stats["crc_errors"] + stats["rejected"]

    # stamps: the epoch's UTC time on the host timeline (the fake's clock is the host clock)
    err = [m.publish_time - utc for utc, (m, _, _) in sorted(by_utc.items())]
    assert max(abs(x) for x in err[10:]) < 3_000_000, f"stamp errors up to {max(map(abs, err)) / 1e6:.2f} ms"
    assert all(m.log_time >= m.publish_time for m, _, _ in by_utc.values())
    info = log_info(out)
    assert info.devices["gnss"]["fixes"] == sum(f.status.status >= 0 for _, f in fixes)
    vel = read(out, "/gnss/velocity", "geometry_msgs/msg/TwistWithCovarianceStamped")
    assert all(abs(math.hypot(v.twist.twist.linear.x, v.twist.twist.linear.y) - 11) < 1.5 for _, v in vel)


@pytest.mark.realtime
def test_unplug_and_replug_resends_init_commands_and_loses_only_the_gap(tmp_path: Path) -> None:
    fake = FakeGnss(tmp_path / "gnss", rate=10.0, faults=GnssFaults(unplug_at=1.2, unplug_for=0.8))
    out = tmp_path / "unplug.mcap"
    commands = ["$PCAS02,100", "hex:b56206080600640001000100"]
    report, recorder = record_with(fake, 3.5, gnss_rig(fake.pty.link, init_commands=commands), out)
    stats = recorder.drivers[0].stats()
    assert stats["disconnects"] == 2 and stats["reconnects"] == 1  # the unplug, then the fake ending
    host = bytes.fromhex(report.host_data_hex)
    xor = functools.reduce(lambda a, b: a ^ b, b"PCAS02,100", 0)
    cmd = b"$PCAS02,100*%02X\r\n" % xor + bytes.fromhex("b56206080600640001000100")
    assert host == cmd * 2 and stats["commands_sent"] == 4, "sent at start and again after the reconnect"
    delivered = {e["utc_ns"] for e in report.epochs if e["delivered"]}
    recorded = {q.utc_ns for _, q in read(out, "/gnss/quality", "sov_msgs/msg/GnssQuality")}
    assert recorded == delivered
    unplug, replug = report.unplugs[0]
    assert not {u for u in delivered if unplug + 30_000_000 < u < replug}
    assert len([u for u in delivered if u > replug]) >= 8
    assert info_ok(out)


def info_ok(out: Path) -> bool:
    info = log_info(out)
    fix = next(t for t in info.topics if t.topic == "/gnss/fix")
    return info.complete and fix.sequence_missing >= 7  # the epochs of the unplug show as a gap


def test_missing_port_is_a_clear_device_error(tmp_path: Path) -> None:
    rig = parse_rig(gnss_rig(tmp_path / "nothing-here"))
    with pytest.raises(DeviceError, match=r"gnss: cannot open .*nothing-here"):
        Recorder(rig, tmp_path / "x.mcap").run(0.1)
    assert not (tmp_path / "x.mcap").exists()


def test_sov_fake_gnss_cli_help_and_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    from sovkit.tools.cli import main

    with pytest.raises(SystemExit) as done:
        main(["fake", "gnss", "--help"])
    assert done.value.code == 0 and "--nmea-file LOG" in capsys.readouterr().out
    link = str(tmp_path / "l")
    csv = tmp_path / "t.csv"
    csv.write_text("t_s,speed_mps,course_deg,quality\n0,1,0,4\n")
    for args, message in [
        (["--rate", "500"], "--rate 500: expected 0.1..50 Hz"),
        (["--trajectory", str(tmp_path / "no.csv")], "cannot read trajectory"),
        (["--trajectory", str(csv)], "first row needs lat_deg"),
        (["--nmea-file", str(tmp_path / "none.log")], "no such file"),
        (["--sentences", "GGA,GSV"], "--sentences 'GGA,GSV'"),
    ]:
        assert main(["fake", "gnss", "--link", link, *args]) == 1
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    assert not Path(link).exists()


@pytest.mark.realtime
def test_sov_fake_gnss_subprocess_feeds_a_recording(tmp_path: Path) -> None:
    link, report_path = tmp_path / "gnss", tmp_path / "gnss.json"
    fake = FakeProcess(
        [
            "fake",
            "gnss",
            "--link",
            str(link),
            "--rate",
            "5",
            "--seconds",
            "2",
            "--report",
            str(report_path),
            "--sentences",
            "GGA,RMC,GSA",
            "--talker",
            "GP",
        ],
        link,
        report_path,
    )
    recorder = Recorder(parse_rig(gnss_rig(link)), tmp_path / "cli.mcap")
    results: list[Any] = []
    rec = threading.Thread(target=lambda: results.append(recorder.run()))
    rec.start()
    try:
        report = fake.wait()
    finally:
        fake.kill()
    time.sleep(0.2)
    recorder.request_stop("test")
    rec.join(20)
    delivered = [e for e in report["epochs"] if e["delivered"]]
    quals = [q for _, q in read(tmp_path / "cli.mcap", "/gnss/quality", "sov_msgs/msg/GnssQuality")]
    assert len(delivered) >= 5 and [q.utc_ns for q in quals] == [e["utc_ns"] for e in delivered]
    assert {q.quality_source for q in quals} == {"GPGGA"} and all(q.fix_mode == 3 for q in quals)


def test_driver_and_registry_satisfy_the_driver_protocol() -> None:
    from sovkit.drivers.base import Driver
    from sovkit.drivers.gnss.config import NmeaSerialConfig
    from sovkit.drivers.gnss.serial import NmeaSerialDriver
    from sovkit.drivers.registry import config_class, driver_class

    assert config_class("nmea-serial") is NmeaSerialConfig and driver_class("nmea-serial") is NmeaSerialDriver
    cfg = NmeaSerialConfig(kind="nmea-serial", port="loop://", init_commands=["$PCAS02,50"], init_delay_s=0.0)
    driver: Driver = NmeaSerialDriver("gnss", cfg)
    assert isinstance(driver, Driver)
    assert [s.topic for s in driver.describe()] == [
        "/gnss/fix",
        "/gnss/velocity",
        "/gnss/quality",
        "/gnss/nmea",
        "/gnss/raw",
    ]
    records: list[Any] = []
    driver.open()  # loop:// echoes what is written: the driver reads back its own init command
    driver.start(records.extend)
    time.sleep(0.3)
    driver.stop()
    sentences = [decoder("nmea_msgs/msg/Sentence")(r.data) for r in records if r.topic == "/gnss/nmea"]
    assert [(s.sentence[:11], s.header.frame_id) for s in sentences] == [("$PCAS02,50*", "gnss")]
    assert driver.stats()["commands_sent"] == 1 and driver.stats()["sentences"] == 1


def timer_threads(name: str) -> list[threading.Thread]:
    return [t for t in threading.enumerate() if t.name == f"sov-{name}-timer" and t.is_alive()]


def wait_for(condition: Any, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, f"timed out after {timeout} s waiting for {what}"
        time.sleep(0.01)


@pytest.mark.realtime
def test_each_crash_and_restart_ends_the_old_housekeeping_thread(tmp_path: Path) -> None:
    """Issue 30 item 7: 5 crashes of the driver thread left 6 housekeeping threads running."""
    from sovkit.drivers.gnss.config import NmeaSerialConfig
    from sovkit.drivers.gnss.serial import NmeaSerialDriver

    fake = FakeGnss(tmp_path / "gnss", rate=20.0)
    feeder = threading.Thread(target=fake.run, args=(120.0,), daemon=True)
    feeder.start()
    wait_for(fake.pty.link.exists, 20, "the fake's pty")
    cfg = NmeaSerialConfig(kind="nmea-serial", port=str(fake.pty.link), init_delay_s=0.0, hold_seconds=0.0)
    driver = NmeaSerialDriver("crashy", cfg)
    driver.restart_backoff = (0.01, 0.05)
    crashes_left = [5]
    after: list[Any] = []

    def emit(records: Any) -> None:  # the recorder's side raises for the first 5 chunks read
        if crashes_left[0] and any(r.topic == "/gnss/raw" for r in records):
            crashes_left[0] -= 1
            raise RuntimeError("sink failed")
        after.extend(records)

    driver.open()
    driver.start(emit)
    try:
        wait_for(lambda: driver.restarts == 5 and any(r.topic == "/gnss/raw" for r in after), 60, "5 restarts")
        assert driver.crashes == 5
        wait_for(lambda: len(timer_threads("crashy")) == 1, 20, "one housekeeping thread (not one per run)")
    finally:
        driver.stop()
        fake.stop()
        feeder.join(20)
    wait_for(lambda: not timer_threads("crashy"), 10, "the housekeeping thread to end after stop")
