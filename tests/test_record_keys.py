"""Keypress labels through a real pty: `sov record` of `sov fake rig` with its stdin on a pty.

The test types a road-type digit, ``n`` and a space the way an operator does and checks
the ``/sov/labels`` records (values, and a time between the host time just before the
key was written and the host time its echo line was read: causality, so no margin) and
that `sov align` labels every pair by the keys in force at its keyframe.
"""

from __future__ import annotations

import os
import pty
import subprocess
import termios
import threading
import time
from pathlib import Path
from typing import IO, Any

import pyarrow.parquet as pq
import pytest
import yaml

from sovkit.acquisition.config import ROAD_TYPES
from sovkit.acquisition.reader import LogReader
from sovkit.schemas.registry import decoder
from tests.conftest import sov_cmd
from tests.test_record_rig import stop_rig

SCENARIO: dict[str, Any] = {
    "scenario": "keys",
    "seed": 4,
    "route": [{"road": "asphalt", "length": 400}],
    "speed": [{"phase": "accelerate", "to": 8.0, "accel": 3.0}, {"phase": "cruise", "duration": 120}],
    "tires": [{"wheel": "fr", "device": "tire_fr"}],
    "camera": {"width": 160, "height": 90, "max_distance": 15.0},
}
DURATION = 11.0


class Lines:
    """Lines of a pipe, each with the CLOCK_MONOTONIC time it was read."""

    def __init__(self, stream: IO[bytes]) -> None:
        self.lines: list[tuple[int, str]] = []
        self._cond = threading.Condition()
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream: IO[bytes]) -> None:
        for raw in stream:
            t = time.monotonic_ns()
            with self._cond:
                self.lines.append((t, raw.decode(errors="replace").rstrip("\n")))
                self._cond.notify_all()

    def wait(self, text: str, timeout: float = 20.0) -> int:
        """Monotonic time of the first line containing ``text``."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for t, line in self.lines:
                    if text in line:
                        return t
                left = deadline - time.monotonic()
                assert left > 0, f"no line with {text!r}: {self.lines[-5:]}"
                self._cond.wait(left)

    def text(self) -> str:
        self._thread.join(timeout=10)
        return "\n".join(line for _, line in self.lines)


def wait_cbreak(fd: int, timeout: float = 30.0) -> None:
    """Wait until the recorder has put the terminal into cbreak mode (keys arrive one by one)."""
    deadline = time.monotonic() + timeout
    while termios.tcgetattr(fd)[3] & termios.ICANON:
        assert time.monotonic() < deadline, "sov record never took the terminal"
        time.sleep(0.01)


@pytest.mark.realtime
def test_keys_typed_on_the_terminal_are_labels_in_the_log_and_the_dataset(tmp_path: Path) -> None:
    scenario = tmp_path / "s.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO))
    rig = tmp_path / "rig.yaml"
    fake = subprocess.Popen(
        sov_cmd("fake", "rig", str(scenario), "--rig-out", str(rig), "--lead", "0.2"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    out = tmp_path / "drive.mcap"
    master, slave = pty.openpty()
    typed: dict[str, tuple[int, int]] = {}  # key -> (monotonic before writing it, monotonic its echo was read)
    try:
        deadline = time.monotonic() + 60
        while not rig.exists():
            assert time.monotonic() < deadline and fake.poll() is None, "sov fake rig wrote no rig"
            time.sleep(0.02)
        rec = subprocess.Popen(
            sov_cmd("record", str(rig), "--out", str(out), "--duration", str(DURATION)),
            stdin=slave,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env={**os.environ, "PYTHONUNBUFFERED": "1"},
        )
        assert rec.stderr is not None and rec.stdout is not None
        err = Lines(rec.stderr)
        try:
            wait_cbreak(slave)
            started = time.monotonic()
            for key, echo, at in (("5", "label: road gravel", 1.5), ("n", "label: lighting night", 5.5)):
                time.sleep(max(0.0, started + at - time.monotonic()))
                before = time.monotonic_ns()
                os.write(master, key.encode())
                typed[key] = (before, err.wait(echo))
            time.sleep(max(0.0, started + 6.5 - time.monotonic()))
            before = time.monotonic_ns()
            os.write(master, b" ")
            typed[" "] = (before, err.wait("event 1 marked"))
            os.write(master, b"?")
            err.wait("keys: 1-6 road type")
            stdout, _ = rec.communicate(timeout=60)
            assert termios.tcgetattr(slave)[3] & termios.ICANON, "the terminal was not restored"
        finally:
            if rec.poll() is None:
                rec.kill()
                rec.wait()
    finally:
        os.close(master)
        os.close(slave)
        stop_rig(fake)
    log = err.text()
    # 3 (degraded) when the busy machine made the fake camera skip a frame; never 4 (lost data)
    assert rec.returncode in (0, 3), log + stdout.decode()
    assert "Traceback" not in log

    reader = LogReader(out)
    dec = decoder("sov_msgs/msg/Label")
    labels = []
    for ch, m in reader.messages():
        if ch.topic == "/sov/labels":
            lab = dec(m.data)
            stamp = lab.header.stamp.sec * 1_000_000_000 + lab.header.stamp.nanosec
            assert stamp == m.log_time == m.publish_time
            labels.append((m.log_time, lab.road_type, lab.lighting, lab.text))
    session = reader.contents.metadata["sov_session"]  # read on the way through the file
    real0, mono0 = int(session["timebase_anchor_realtime_ns"]), int(session["timebase_anchor_monotonic_ns"])
    assert [x[1:] for x in labels] == [
        ("", "day", "start"),
        ("gravel", "day", ""),
        ("gravel", "night", ""),
        ("gravel", "night", "event 1"),
    ]
    assert ROAD_TYPES[5 - 1] == "gravel"  # the rig has no labels section: the paper's six, key 5
    for (t, *_), key in zip(labels[1:], ("5", "n", " "), strict=True):
        before, seen = (real0 + (mono - mono0) for mono in typed[key])  # the recorder's host timeline
        assert before <= t <= seen, (key, before, t, seen)

    ds = tmp_path / "ds"
    res = subprocess.run(
        sov_cmd("align", str(out), "--out", str(ds), "-q"), capture_output=True, text=True, check=False
    )
    assert res.returncode == 0, res.stderr
    idx = pq.read_table(ds / "index.parquet").to_pydict()
    t_gravel, t_night = labels[1][0], labels[2][0]
    rows = list(zip(idx["t0_ns"], idx["road_type"], idx["lighting"], strict=True))
    expected = [
        ("", "day") if t0 < t_gravel else ("gravel", "day") if t0 < t_night else ("gravel", "night") for t0, *_ in rows
    ]
    assert [(r, light) for _, r, light in rows] == expected
    day, night = expected.count(("gravel", "day")), expected.count(("gravel", "night"))
    print(f"MARGIN keys_pairs gravel_day={day}/1 gravel_night={night}/1")  # at least 1 each
    assert day >= 1 and night >= 1, rows
