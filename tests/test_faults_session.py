"""Issue 30, items 4-6: recovering a session killed right after a cut, loss at stop, shutdown that never hangs.

Item 4 kills `sov record` of `sov fake tire` right after a cut and recovers the session with
`sov recover`; item 5 records through the Ticker-style test drivers and a real NTRIP client;
item 6 stops the online predictor and the live listener with a full queue and a dead consumer.
"""

from __future__ import annotations

import json
import os
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from sovkit.acquisition.session import SessionWriter, manifest_path
from sovkit.record import Record, TopicSpec
from sovkit.tools.cli import main
from tests.conftest import sov_cmd
from tests.test_faults_recorder import uint32
from tests.test_faults_writer import write_rig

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
    session = SessionWriter(tmp_path / "d.mcap", 0, compression="none", split_bytes=1, grace_ns=0)
    session.register(spec)
    for i in range(3):
        session.write_many([Record(spec.topic, i * 10**9, i * 10**9, uint32(i), i)])
        session.tick(i * 10**9 + 1)
    session.finish()
    manifest = str(manifest_path(tmp_path / "d.mcap"))
    writes = [i for i, e in enumerate(events) if e == ("replace", manifest)]
    assert len(writes) >= 3, events
    for i in writes:  # the temporary file before the rename, the directory after it
        assert ("fsync", manifest + ".tmp") in events[max(0, i - 1) : i], events[: i + 1]
        assert events[i + 1] == ("fsync", str(tmp_path)), events[i : i + 2]
    parts = len(session.parts)
    assert parts >= 3 and sum(e == ("fsync", str(tmp_path)) for e in events) >= len(writes) + parts, events
