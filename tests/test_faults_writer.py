"""Issue 30, items 1-3 and 12 (part): a dead writer, a broken status pipe, SIGHUP, slow fsyncs, a count race.

Each runs `sov record` of `sov fake tire` (a pty) in a subprocess and reads the log with
``mcap``'s own reader: the log is whole (summary, footer) and the exit code says what was lost.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest
import yaml
from mcap.reader import make_reader

from sovkit.acquisition.session import SessionWriter
from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import encoder
from tests.conftest import sov_cmd, tire_rig, wait_for

SUMMARY = "sov_session_summary"


def write_rig(tmp: Path, port: Path, **output: Any) -> Path:
    data = tire_rig(port, 500)
    data["output"] = {**data["output"], "compression": "none", **output}
    rig = tmp / "rig.yaml"
    rig.write_text(yaml.safe_dump(data))
    return rig


def read_log(path: Path) -> tuple[dict[str, int], dict[str, dict[str, str]], int]:
    """Messages per topic, metadata by name, and the chunk count, all through ``mcap``'s reader."""
    counts: dict[str, int] = {}
    with path.open("rb") as f:
        reader = make_reader(f)
        for _, channel, _ in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        summary = reader.get_summary()
        chunks = len(summary.chunk_indexes) if summary is not None else -1
    return counts, metadata, chunks


@pytest.mark.realtime
def test_an_existing_part_at_a_cut_ends_the_drive_with_exit_4_and_the_summary(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire("--rate", "500", "--seconds", "30")
    rig = write_rig(tmp_path, fake.link, split_bytes=65536)
    squatter = tmp_path / "drive_0001.mcap"
    squatter.write_bytes(b"another drive")
    rec = subprocess.run(
        sov_cmd("record", str(rig), "--out", str(tmp_path / "drive.mcap"), "--duration", "20", "-q"),
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert rec.returncode == 4, rec.stdout + rec.stderr
    errors = [line for line in rec.stderr.splitlines() if "exists already" in line]
    assert len(errors) == 1 and str(squatter) in errors[0], rec.stderr
    assert "Traceback" not in rec.stderr
    assert squatter.read_bytes() == b"another drive"
    counts, metadata, _ = read_log(tmp_path / "drive_0000.mcap")
    assert counts["/tire/fr/raw"] > 0
    summary = metadata[SUMMARY]
    assert summary["stopped_by"] == "writer error"
    assert "exists already" in json.loads(summary["devices"])["recorder"]["failure"]


@pytest.mark.realtime
def test_a_closed_status_pipe_never_ends_the_drive(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire("--rate", "500", "--seconds", "30")
    rig = write_rig(tmp_path, fake.link)
    out = tmp_path / "drive.mcap"
    proc = subprocess.Popen(  # `sov record ... 2>&1 | tee` and tee ends
        sov_cmd("record", str(rig), "--out", str(out), "--duration", "4"),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    assert proc.stdout is not None
    first = proc.stdout.readline()  # the first status line
    proc.stdout.close()
    assert proc.wait(timeout=60) == 0, first
    counts, metadata, _ = read_log(out)
    summary = metadata[SUMMARY]
    assert summary["stopped_by"] == "duration"
    sent = json.loads(summary["devices"])["tire_fr"]
    assert counts["/tire/fr/accel"] == sent["samples"] > 0


@pytest.mark.realtime
def test_sighup_finishes_the_drive_like_sigterm(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire("--rate", "500", "--seconds", "30")
    rig = write_rig(tmp_path, fake.link)
    out = tmp_path / "drive.mcap"
    proc = subprocess.Popen(sov_cmd("record", str(rig), "--out", str(out), "-q"), stderr=subprocess.PIPE)
    try:
        wait_for(out, timeout=30)
        time.sleep(1.0)
        proc.send_signal(signal.SIGHUP)  # the SSH session dropped
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err.decode()
    counts, metadata, _ = read_log(out)
    assert metadata[SUMMARY]["stopped_by"] == "SIGHUP"
    assert counts["/tire/fr/raw"] > 0


@pytest.mark.realtime
def test_one_slow_fsync_does_not_make_every_batch_an_fsync(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire("--rate", "500", "--seconds", "30")
    seconds = 4.0
    rig = write_rig(tmp_path, fake.link, fsync_delays=[0.0, 0.6])  # the second fsync takes 0.6 s more
    out = tmp_path / "drive.mcap"
    rec = subprocess.run(
        sov_cmd("record", str(rig), "--out", str(out), "--duration", str(seconds), "-q"),
        capture_output=True,
        text=True,
        timeout=90,
        check=False,
    )
    assert rec.returncode == 0, rec.stdout + rec.stderr
    counts, _, chunks = read_log(out)
    assert counts["/tire/fr/raw"] > 0
    # every 0.5 s: ~2 per second; allowed: the bound (4/s at flush_seconds 0.5) + the flush after the slow one
    print(f"MARGIN slow_fsync chunks={chunks} in {seconds} s")
    assert 0 < chunks <= 4 * seconds + 3, chunks


def test_topic_counts_can_be_read_while_the_writer_adds_topics(tmp_path: Path) -> None:
    specs = [TopicSpec(f"/test/{i}", "std_msgs/msg/Header") for i in range(3000)]
    data = encoder("std_msgs/msg/Header")({"stamp": {"sec": 0, "nanosec": 0}, "frame_id": "x"})
    session = SessionWriter(tmp_path / "race.mcap", 0, compression="none")
    for spec in specs:
        session.register(spec)
    errors: list[BaseException] = []
    done = threading.Event()

    def read() -> None:
        try:
            while not done.is_set():
                session.topic_counts()
        except RuntimeError as exc:  # dictionary changed size during iteration
            errors.append(exc)

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    reader = threading.Thread(target=read)
    try:
        reader.start()
        for i, spec in enumerate(specs):
            session.write_many([Record(spec.topic, i, i, data, 0)])
    finally:
        done.set()
        reader.join()
        sys.setswitchinterval(old)
    session.finish()
    assert not errors, errors
    assert sum(session.topic_counts().values()) == len(specs)
