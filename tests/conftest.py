"""Shared fixtures: rigs for fakes on ptys, subprocess helpers."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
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


# --- the suite on every core (pytest-xdist; pyproject.toml's addopts: -n 3 --dist loadgroup) ------------
# The real-time tests (marker `realtime`: wall-clock timing through ptys, buses, fakes) form one xdist
# group, so one worker runs them one after another, at normal priority. Every other test runs at
# SCHED_IDLE: it takes only the CPU that the real-time test and its processes leave, so a real-time
# test sees the machine as if it ran alone. The rest are grouped by module (a module's fixtures are
# made once), and the longest start first.
LONGEST_FIRST = ("test_extras", "test_vtsyn_learning", "test_online", "test_alignment_wheel", "test_eval_e2e",
                 "test_alignment_sim", "test_alignment_store", "test_vtsyn_ddp", "test_vtsyn_road", "test_cli",
                 "test_dataset_stream", "test_layout")  # fmt: skip
REALTIME_GROUP = "realtime"


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """Realtime tests into one group (first), the others by module (the longest modules first)."""

    def rank(item: pytest.Item) -> int:
        if item.get_closest_marker("realtime"):
            return 0
        module = item.module.__name__.rsplit(".", 1)[-1] if getattr(item, "module", None) else ""
        return 1 + (LONGEST_FIRST.index(module) if module in LONGEST_FIRST else len(LONGEST_FIRST))

    for item in items:
        if item.get_closest_marker("realtime"):
            item.add_marker(pytest.mark.xdist_group(REALTIME_GROUP))
        elif getattr(item, "module", None) is not None:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__.rsplit(".", 1)[-1]))
    items.sort(key=rank)  # stable: a module's tests keep their order


@pytest.hookimpl(tryfirst=True)
def pytest_runtest_setup(item: pytest.Item) -> None:
    """A ``cuda`` test skips without a CUDA device. Under xdist: normal priority for a real-time test,
    SCHED_IDLE (children too) for the others."""
    if item.get_closest_marker("cuda"):
        import torch

        if not torch.cuda.is_available():
            pytest.skip("no CUDA device (torch.cuda.is_available() is false)")
    if "PYTEST_XDIST_WORKER" not in os.environ or not hasattr(os, "sched_setscheduler"):
        return
    policy = os.SCHED_OTHER if item.get_closest_marker("realtime") else os.SCHED_IDLE
    try:
        if os.sched_getscheduler(0) != policy:
            os.sched_setscheduler(0, policy, os.sched_param(0))
    except OSError:  # not allowed back to SCHED_OTHER without CAP_SYS_NICE: the test runs as it is
        pass


def shared(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """A directory made once per test run and shared by every xdist worker: the first caller runs
    ``build(dir)`` under a lock, the others wait for it and reuse the result."""
    base = tmp_path_factory.getbasetemp()
    root = base.parent if "PYTEST_XDIST_WORKER" in os.environ else base  # the run's folder, above the workers'
    out, done = root / f"shared-{name}", root / f"shared-{name}.done"
    with open(root / f"shared-{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not done.exists():
                if out.exists():  # a builder that failed before: start again
                    import shutil

                    shutil.rmtree(out)
                out.mkdir()
                build(out)
                done.touch()
        finally:
            with contextlib.suppress(OSError):
                fcntl.flock(lock, fcntl.LOCK_UN)
    return out


@contextlib.contextmanager
def tmpfs(where: Path, size: str, why_skip: str = "") -> Iterator[Path]:
    """A real tmpfs of ``size`` (e.g. "8m") mounted at ``where`` (needs CAP_SYS_ADMIN, e.g. root in a
    container); the test is skipped where it cannot be mounted."""
    where.mkdir()
    p = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(where)], capture_output=True,
                       check=False)  # fmt: skip
    if p.returncode != 0:
        pytest.skip(f"cannot mount a small tmpfs here ({p.stderr.decode().strip() or p.returncode}){why_skip}")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], check=False)
