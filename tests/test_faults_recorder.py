"""Issue 11, faults 2, 3, 6-9: supervision, stats, stop accounting, reader, errors, secrets."""

from __future__ import annotations

import ast
import json
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import SUMMARY_METADATA, Recorder
from sovkit.configtools import REDACTED
from sovkit.drivers.base import ThreadedDriver
from sovkit.drivers.tire.can import TireCanDriver
from sovkit.drivers.tire.can_protocol import LayoutError, packaged_dbc
from sovkit.errors import ConfigError, LogFormatError, SovError
from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import encoder
from sovkit.timebase import now_ns
from tests.test_writer import write_log

ROOT = Path(__file__).resolve().parents[1]
SPEC = TopicSpec("/test/x", "std_msgs/msg/Header")


def uint32(v: int) -> bytes:
    return encoder("std_msgs/msg/Header")({"stamp": {"sec": v, "nanosec": 0}, "frame_id": "x"})


class Ticker(ThreadedDriver):
    """A test driver: one record every 10 ms; its run() raises ``crash_times`` times first."""

    def __init__(self, name: str, crash_times: int = 0, ignore_stop_s: float = 0.0) -> None:
        super().__init__(name)
        self.restart_backoff = (0.05, 0.2)
        self.crash_times, self.ignore_stop_s, self.sent = crash_times, ignore_stop_s, 0

    def describe(self) -> list[TopicSpec]:
        return [SPEC]

    def open(self) -> None:
        pass

    def run(self, stop: threading.Event) -> None:
        while not stop.wait(0.01):
            self.emit([Record(SPEC.topic, now_ns(), now_ns(), uint32(self.sent), self.sent)])
            self.sent += 1
            if self.crash_times and self.sent % 20 == 0:
                self.crash_times -= 1
                raise RuntimeError("driver bug")
        end = time.monotonic() + self.ignore_stop_s
        while time.monotonic() < end:  # a thread that does not stop in time, still emitting
            time.sleep(0.05)
            self.emit([Record(SPEC.topic, now_ns(), now_ns(), uint32(self.sent), self.sent)])
            self.sent += 1

    def stats(self) -> dict[str, float | int | str]:
        supervision = getattr(self, "supervision_stats", dict)  # (also runs against the code before issue 11)
        return {"sent": self.sent, **supervision()}


class BadStats(Ticker):
    """Its counters raise once, as a clock fit read at the wrong moment did."""

    def __init__(self, name: str) -> None:
        super().__init__(name)
        self.calls = 0

    def stats(self) -> dict[str, float | int | str]:
        self.calls += 1
        if self.calls == 2:
            raise KeyError(3)
        return super().stats()


RIG = parse_rig(
    {
        "rig": "t",
        "output": {"compression": "none", "flush_seconds": 0.2},
        "devices": {"unused": {"kind": "tire-serial", "port": "loop://", "wheel": "fr"}},
    }
)


def record(drivers: list[Any], path: Path, seconds: float) -> tuple[LogReader, list[Any], Recorder]:
    recorder = Recorder(RIG, path, drivers=drivers, diagnostics_period=0.2)
    recorder.run(seconds)
    reader = LogReader(path)
    msgs = list(reader.messages())
    return reader, msgs, recorder


def test_a_driver_thread_that_dies_is_counted_shown_and_restarted(tmp_path: Path) -> None:
    d = Ticker("t", crash_times=2)
    recorder = Recorder(RIG, tmp_path / "a.mcap", drivers=[d], diagnostics_period=0.2)
    went_on = 0

    def until_it_went_on(_status: object) -> None:  # not a fixed time: a loaded machine starts slowly
        nonlocal went_on
        if d.restarts == 2 and d.sent > 100:
            went_on += 1
            if went_on > 2:  # two diagnostics periods more, so the last crash is reported
                recorder.request_stop("test")

    recorder.run(60.0, on_tick=until_it_went_on)
    reader = LogReader(tmp_path / "a.mcap")
    msgs = list(reader.messages())
    summary = json.loads(reader.contents.metadata[SUMMARY_METADATA]["devices"])["t"]
    assert summary["crashes"] == 2 and summary["restarts"] == 2
    assert "RuntimeError: driver bug" in summary["last_failure"]
    assert d.sent > 100  # it went on after each crash
    diags = [m for ch, m in msgs if ch.topic == "/diagnostics"]
    assert any(b"crashes" in m.data and b"increased: crashes" in m.data for m in diags)


def test_stats_that_raise_do_not_end_the_recording(tmp_path: Path) -> None:
    reader, msgs, _ = record([BadStats("b")], tmp_path / "b.mcap", 1.0)
    assert reader.contents.has_footer and SUMMARY_METADATA in reader.contents.metadata
    diags = [m.data for ch, m in msgs if ch.topic == "/diagnostics"]
    assert any(b"stats_error" in d and b"KeyError" in d for d in diags)


def test_records_after_a_stop_that_timed_out_are_counted_as_lost(tmp_path: Path) -> None:
    d = Ticker("slow", ignore_stop_s=0.8)
    d.stop_timeout_s = 0.2  # (ignored by the code before issue 11: its join waits 5 s)
    reader, msgs, recorder = record([d], tmp_path / "c.mcap", 0.5)
    assert d._thread is not None
    d._thread.join(5.0)  # the thread ends after its late records
    written = sum(ch.topic == SPEC.topic for ch, _ in msgs)
    summary = json.loads(reader.contents.metadata[SUMMARY_METADATA]["devices"])["slow"]
    assert summary["stop_timed_out"] == 1  # the log says records may be missing after its end
    lost = recorder.lost_at_stop["slow"]
    assert lost > 0
    assert written + lost == d.sent  # every record written or counted
    assert summary.get("records_lost_at_stop", 0) <= lost


def test_reader_only_a_cut_is_truncation(tmp_path: Path) -> None:
    path = tmp_path / "full.mcap"
    write_log(path, n=3000, compression="zstd", chunk_size=20_000)
    data = bytearray(path.read_bytes())
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(bytes(data[: len(data) // 2]))
    r = LogReader(cut)
    assert list(r.messages()) and r.contents.truncated
    # zero-filled blocks after the cut (power loss): still a cut
    zeros = tmp_path / "zeros.mcap"
    zeros.write_bytes(bytes(data[: len(data) // 2]) + b"\0" * 70_000)
    r = LogReader(zeros)
    assert list(r.messages()) and r.contents.truncated
    # bytes after the damage that are not a cut: an error with its cause
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data[: len(data) // 2]) + b"\0" * 70_000 + bytes(data[len(data) // 2 :]))
    with pytest.raises(LogFormatError, match=r"damaged near byte \d+ \(ZstdError"):
        list(LogReader(bad).messages())


def test_layout_errors_are_config_errors_and_no_bare_sov_error_is_raised(tmp_path: Path) -> None:
    assert issubclass(LayoutError, ConfigError)
    dbc = tmp_path / "tire.dbc"
    dbc.write_bytes(packaged_dbc().read_bytes())
    rig = parse_rig(
        {
            "rig": "t",
            "devices": {
                "tire": {
                    "kind": "tire-can",
                    "interface": "virtual",
                    "channel": "x",
                    "wheel": "fr",
                    "dbc": str(dbc),
                    "signals": {
                        "message": "TireAccel",
                        "x": "accel_x",
                        "y": "accel_y",
                        "z": "accel_z",
                        "time": "t_10us",
                    },
                }
            },
        }
    )
    dbc.unlink()  # gone between validation and opening: one line at the CLI, not a traceback
    with pytest.raises(SovError, match="no such file"):
        TireCanDriver("tire", rig.devices["tire"])
    bare = []
    for py in (ROOT / "sovkit").rglob("*.py"):
        for node in ast.walk(ast.parse(py.read_text())):
            if isinstance(node, ast.Raise) and isinstance(node.exc, ast.Call):
                func = node.exc.func
                if isinstance(func, ast.Name) and func.id == "SovError":
                    bare.append(f"{py.relative_to(ROOT)}:{node.lineno}")
    assert not bare, f"raise a SovError subclass: {bare}"


def test_ntrip_password_never_enters_the_log(tmp_path: Path) -> None:
    password = "pw-Zq8#never-in-logs"  # noqa: S105 - the test's own secret
    text = yaml.safe_dump(
        {
            "rig": "secret-test",
            "output": {"compression": "none"},
            "devices": {
                "gnss": {
                    "kind": "nmea-serial",
                    "port": "loop://",
                    "ntrip": {"caster": "127.0.0.1", "port": 9, "mountpoint": "M", "user": "u", "password": password},
                }
            },
        }
    )
    text += f"# old password was {password}\n"
    rig = parse_rig(yaml.safe_load(text))
    assert rig.devices["gnss"].ntrip.password == password  # type: ignore[attr-defined] # still usable in memory
    out = tmp_path / "s.mcap"
    Recorder(rig, out, rig_text=text, diagnostics_period=0.2).run(0.6)
    raw = out.read_bytes()
    assert password.encode() not in raw
    assert password[3:12].encode() not in raw
    reader = LogReader(out)
    list(reader.messages())
    devices = json.loads(reader.contents.metadata["sov_session"]["devices"])
    assert devices["gnss"]["ntrip"]["password"] == REDACTED
    attached = next(a.data for a in reader.contents.attachments if a.name == "rig.yaml")
    assert yaml.safe_load(attached)["devices"]["gnss"]["ntrip"]["user"] == "u"
