"""Issue 30, items 4-6: recovering a session killed right after a cut, loss at stop, shutdown that never hangs.

Item 4 kills `sov record` of `sov fake tire` right after a cut and recovers the session with
`sov recover`; item 5 records through the Ticker-style test drivers and a real NTRIP client;
item 6 stops the online predictor and the live listener with a full queue and a dead consumer.
"""

from __future__ import annotations

import json
import os
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.live import FoxgloveLive
from sovkit.acquisition.online import OnlinePredictor
from sovkit.acquisition.recorder import SUMMARY_METADATA, Recorder
from sovkit.acquisition.session import SessionWriter, manifest_path
from sovkit.alignment.windows import WindowParams
from sovkit.record import Record, TopicSpec
from sovkit.tools.cli import main
from sovkit.tools.info import log_info
from tests.conftest import sov_cmd
from tests.test_faults_recorder import RIG, SPEC, Ticker, uint32
from tests.test_faults_writer import write_rig
from tests.test_online_policy import Clock, StubModel

RECOVERY = "sov_recovery"


# --- item 4: a session whose newest part is empty or missing --------------------------------------------


def poll(check: Callable[[], bool], timeout: float, what: str) -> None:
    """Wait until ``check()`` (generous ``timeout``, polled every 10 ms)."""
    deadline = time.monotonic() + timeout
    while not check():
        if time.monotonic() > deadline:
            raise TimeoutError(what)
        time.sleep(0.01)


def listed_parts(manifest: Path) -> int:
    try:
        return len(json.loads(manifest.read_text())["parts"])
    except (OSError, ValueError, KeyError):
        return 0


def killed_after_a_cut(fake_tire: Any, tmp: Path) -> Path:
    """`sov record` with parts, SIGKILLed once the manifest lists a second part; returns the manifest."""
    fake = fake_tire("--rate", "500", "--seconds", "60")
    rig = write_rig(tmp, fake.link, split_bytes=65536)
    out = tmp / "drive.mcap"
    proc = subprocess.Popen(sov_cmd("record", str(rig), "--out", str(out), "-q"), stderr=subprocess.PIPE)
    try:
        poll(lambda: listed_parts(manifest_path(out)) >= 2 or proc.poll() is not None, 60, "no cut")
    finally:
        proc.kill()
        proc.wait(timeout=30)
    assert listed_parts(manifest_path(out)) >= 2, proc.stderr.read().decode() if proc.stderr else ""
    return manifest_path(out)


def read_recovered(path: Path) -> tuple[dict[str, int], dict[str, dict[str, str]], int]:
    """Messages per topic, metadata by name and the summary's message count, through ``mcap``'s reader."""
    counts: dict[str, int] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    return counts, metadata, summary.statistics.message_count


@pytest.mark.realtime
@pytest.mark.parametrize("damage", ["empty", "missing"])
def test_recover_of_a_session_killed_after_a_cut_skips_its_empty_or_missing_newest_part(
    fake_tire: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str], damage: str
) -> None:
    manifest = killed_after_a_cut(fake_tire, tmp_path)
    parts = [tmp_path / p["file"] for p in json.loads(manifest.read_text())["parts"]]
    newest = parts[-1]
    if damage == "empty":
        newest.write_bytes(b"")  # the 0-byte part a kill in the half second after a cut leaves
    else:
        newest.unlink()
    out = tmp_path / "fixed.mcap"
    assert main(["recover", str(manifest), "--out", str(out)]) == 0, capsys.readouterr().err
    printed = capsys.readouterr().out
    assert f"skipped {newest}" in printed, printed
    counts, metadata, total = read_recovered(out)
    assert counts["/tire/fr/raw"] > 0 and sum(counts.values()) == total
    assert "sov_session" in metadata
    assert str(newest) in json.loads(metadata[RECOVERY]["skipped"])[0]
    assert sorted(p.name for p in tmp_path.glob("*fixed*")) == ["fixed.mcap"]  # no temporary left


@pytest.mark.realtime
def test_a_failed_recovery_leaves_no_output_and_a_retry_gives_the_same_error(
    fake_tire: Any, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    manifest = killed_after_a_cut(fake_tire, tmp_path)
    first = tmp_path / json.loads(manifest.read_text())["parts"][0]["file"]
    data = first.read_bytes()
    first.write_bytes(data[:4] + b"\0" * (len(data) - 4))  # not a log any more: nothing can be recovered
    out = tmp_path / "fixed.mcap"
    errors = []
    for _ in range(2):
        assert main(["recover", str(manifest), "--out", str(out)]) == 1
        errors.append(capsys.readouterr().err)
        assert not list(tmp_path.glob("*fixed*")), errors  # neither the output nor a temporary
    assert errors[0] == errors[1] and "exists already" not in errors[1], errors
    assert len(errors[0].strip().splitlines()) == 1 and str(first) in errors[0], errors


def test_manifest_and_new_parts_are_fsynced_with_their_directory(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_fsync, real_replace = os.fsync, os.replace
    events: list[tuple[str, str]] = []

    def fsync(fd: int) -> None:
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(src: Any, dst: Any) -> None:
        events.append(("replace", str(dst)))
        real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    spec = TopicSpec("/test/x", "std_msgs/msg/Header")
    root = tmp_path.resolve()  # as /proc/self/fd names it
    session = SessionWriter(root / "d.mcap", 0, compression="none", split_bytes=1, grace_ns=0)
    session.register(spec)
    for i in range(3):
        session.write_many([Record(spec.topic, i * 10**9, i * 10**9, uint32(i), i)])
        session.tick(i * 10**9 + 1)
    session.finish()
    manifest, directory = str(manifest_path(root / "d.mcap")), str(root)
    writes = [i for i, e in enumerate(events) if e == ("replace", manifest)]
    assert len(writes) >= 3, events
    for i in writes:  # the temporary file before the rename, the directory after it
        assert ("fsync", manifest + ".tmp") in events[max(0, i - 1) : i], events[: i + 1]
        assert events[i + 1] == ("fsync", directory), events[i : i + 2]
    parts = len(session.parts)
    assert parts >= 3 and sum(e == ("fsync", directory) for e in events) >= len(writes) + parts, events


# --- item 5: loss at stop, a stop that timed out, NTRIP failures reach the verdict ----------------------


class Straggler(Ticker):
    """Its thread goes on after a stop that timed out; the recorder's next stats() read waits for 3 more records."""

    def stats(self) -> dict[str, float | int | str]:
        if self.stop_timed_out:  # the recorder closed its input by now: what comes is lost at stop
            target = self.sent + 3
            poll(lambda: self.sent >= target, 30, "the straggling thread emitted nothing")
        return super().stats()


class Stuck(Ticker):
    """A Ticker (records every 10 ms) whose thread, after stop, hangs ``hang_s`` without emitting anything."""

    def __init__(self, name: str, hang_s: float) -> None:
        super().__init__(name)
        self.hang_s = hang_s

    def run(self, stop: threading.Event) -> None:
        super().run(stop)
        time.sleep(self.hang_s)


def info_reasons(path: Path) -> str:
    return "; ".join(log_info(path).reasons)


@pytest.mark.realtime
def test_records_lost_at_stop_make_the_drive_lost_data(tmp_path: Path) -> None:
    d = Straggler("slow", ignore_stop_s=10.0)
    d.stop_timeout_s = 0.2
    out = tmp_path / "lost.mcap"
    result = Recorder(RIG, out, drivers=[d], diagnostics_period=0.2).run(0.5)
    assert result.summary is not None
    assert result.exit_code == 4, result.summary.format()
    assert any("records_lost_at_stop" in r for r in result.summary.reasons), result.summary.reasons
    with out.open("rb") as f:
        summary = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}[SUMMARY_METADATA]
    assert json.loads(summary["devices"])["slow"]["records_lost_at_stop"] >= 3
    assert "slow: records_lost_at_stop=" in info_reasons(out)


@pytest.mark.realtime
def test_a_stop_that_timed_out_makes_the_drive_degraded(tmp_path: Path) -> None:
    d = Stuck("stuck", hang_s=1.0)
    d.stop_timeout_s = 0.1
    out = tmp_path / "stuck.mcap"
    result = Recorder(RIG, out, drivers=[d], diagnostics_period=0.2).run(0.5)
    assert result.summary is not None
    assert result.exit_code == 3, result.summary.format()
    assert any("stuck: stop_timed_out" in r for r in result.summary.reasons), result.summary.reasons
    assert "stuck: stop_timed_out=1" in info_reasons(out)


@pytest.mark.realtime
def test_ntrip_failures_make_the_drive_degraded(tmp_path: Path) -> None:
    rig = parse_rig(
        {
            "rig": "ntrip-test",
            "output": {"compression": "none", "flush_seconds": 0.2},
            "devices": {
                "gnss": {
                    "kind": "nmea-serial",
                    "port": "loop://",
                    "ntrip": {"caster": "127.0.0.1", "port": 9, "mountpoint": "M", "backoff_s": 0.1},
                }
            },
        }
    )
    out = tmp_path / "ntrip.mcap"
    recorder = Recorder(rig, out, diagnostics_period=0.2)

    def until_an_error(status: Any) -> None:  # a refused connection (nothing listens on port 9)
        if int(status.devices.get("gnss", {}).get("ntrip_errors", 0)):
            recorder.request_stop("test")

    result = recorder.run(30.0, on_tick=until_an_error)
    assert result.stopped_by == "test" and result.summary is not None
    assert result.exit_code == 3, result.summary.format()
    assert any(r.startswith("gnss:") and "ntrip_errors" in r for r in result.summary.reasons), result.summary.reasons
    assert "gnss: ntrip_errors=" in info_reasons(out)


# --- item 6: shutdown with a full queue and a dead consumer ---------------------------------------------


def stops_within(stop: Callable[[], None], seconds: float = 20.0) -> bool:
    """True when ``stop()`` returned within ``seconds`` (a hung stop stays behind in a daemon thread)."""
    t = threading.Thread(target=stop, daemon=True)
    t.start()
    t.join(seconds)
    return not t.is_alive()


def test_online_stop_returns_when_the_align_thread_died_with_a_full_queue() -> None:
    p = OnlinePredictor(StubModel(Clock(), 1.0), WindowParams(length=64), 0.55, "fr", "front", queue_batches=2)
    p.start(lambda records: None)
    p.tap([Record("/sov/labels", 1, 1, b"not a label")])  # the align thread fails on it
    poll(lambda: bool(p.stats.failure), 30, "the align thread did not fail")
    while not p.stats.input_shed:  # nobody takes from the queue any more: it fills
        p.tap([Record("/sov/labels", 2, 2, b"")])
    assert stops_within(lambda: p.stop(timeout=1.0)), "OnlinePredictor.stop() hung"


def test_live_stop_returns_when_its_serving_thread_died_with_a_full_queue() -> None:
    live = FoxgloveLive(port=0, queue_batches=1)
    live.start()
    try:
        live.on_specs([SPEC])
        live.on_records([Record(SPEC.topic, 1, 1, None, 0)])  # type: ignore[arg-type] # the serving thread dies on it
        poll(lambda: not any(t.name == "sov-live" for t in threading.enumerate()), 30, "sov-live did not die")
        while not live.stats.batches_dropped:  # nobody takes from the queue any more: it fills
            live.on_records([Record(SPEC.topic, 2, 2, uint32(2), 1)])
        assert stops_within(live.stop), "FoxgloveLive.stop() hung"
    finally:
        if live._server is not None:
            live._server.stop()
