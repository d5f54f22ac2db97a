"""Shared fixtures: rigs for fakes on ptys, subprocess helpers."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[1]


def sov_cmd(*args: str) -> list[str]:
    """The `sov` command run by this interpreter (works without the console script)."""
    return [sys.executable, "-m", "sovkit.tools.cli", *args]


SIM_T0_NS = 1_797_000_000_000_000_000  # 2026-12-11 14:40 UTC: fixed, so a seed makes the same log every run


def simulate_text(tmp: Path, name: str, text: str, seconds: float) -> Path:
    """``sov simulate`` the scenario ``text`` for ``seconds`` into ``tmp/name.mcap``."""
    scenario = tmp / f"{name}.yaml"
    scenario.write_text(text)
    out = tmp / f"{name}.mcap"
    proc = subprocess.run(
        sov_cmd(
            "simulate", str(scenario), "--out", str(out), "--duration", str(seconds), "--t0-ns", str(SIM_T0_NS), "-q"
        ),
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert proc.returncode == 0, proc.stderr
    return out


def wait_for(path: Path, timeout: float = 10.0) -> None:
    """Wait until ``path`` exists (a fake's pty link)."""
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path} did not appear")
        time.sleep(0.01)


class FakeProcess:
    """A `sov fake ...` subprocess with its report."""

    def __init__(self, args: list[str], link: Path, report: Path) -> None:
        self.link, self.report_path = link, report
        self.proc = subprocess.Popen(
            sov_cmd(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, env={**os.environ, "PYTHONUNBUFFERED": "1"}
        )
        wait_for(link)

    def wait(self, timeout: float = 30.0) -> dict[str, Any]:
        _, err = self.proc.communicate(timeout=timeout)
        assert self.proc.returncode == 0, err.decode()
        return dict(json.loads(self.report_path.read_text()))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()


@pytest.fixture
def fake_tire(tmp_path: Path) -> Iterator[Any]:
    """Factory: start `sov fake tire` with extra args; killed at teardown."""
    procs: list[FakeProcess] = []

    def start(*extra: str, name: str = "tire_fr") -> FakeProcess:
        link = tmp_path / name
        report = tmp_path / f"{name}.json"
        p = FakeProcess(["fake", "tire", "--link", str(link), "--report", str(report), *extra], link, report)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.kill()


def tire_rig(port: Path, rate: float, **device: Any) -> dict[str, Any]:
    """A one-tire rig dict for ``parse_rig``."""
    return {
        "rig": "test-rig",
        "output": {"compression": "zstd", "flush_seconds": 0.5},
        "devices": {"tire_fr": {"kind": "tire-serial", "port": str(port), "wheel": "fr", "rate": rate, **device}},
    }
