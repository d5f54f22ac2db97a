"""Simulated paired datasets for the vtSyn tests, made once per session through the CLI.

Two drives of the same three-road scenario (asphalt at 10 m/s by day, gravel at 7 m/s by
day, mud at 4.5 m/s by night) with different seeds, so different road realisations and
images: ``train`` trains, ``heldout`` is the drive the learning test evaluates on.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

from tests.conftest import SIM_T0_NS, sov_cmd

SCENARIO = """
scenario: vtsyn-test-{seed}
seed: {seed}
route:
  - {{road: asphalt, length: 150, lighting: day}}
  - {{road: gravel, length: 150, lighting: day}}
  - {{road: muddy, length: 130, lighting: night}}
speed:
  - {{phase: accelerate, to: 10.0, accel: 5.0}}
  - {{phase: cruise, distance: 135}}
  - {{phase: brake, to: 7.0, decel: 3.0}}
  - {{phase: cruise, distance: 140}}
  - {{phase: brake, to: 4.5, decel: 2.0}}
  - {{phase: cruise, distance: 200}}
camera: {{width: 96, height: 54, fps: 30}}
"""
ALIGN = "split: {by: drive, val: 0.0, test: 0.0}\n"
LENGTH = 256  # points per 19.4 m window (7.6 cm grid)


def _run(args: list[str]) -> None:
    proc = subprocess.run(sov_cmd(*args), capture_output=True, text=True, timeout=300)
    if proc.returncode:
        raise RuntimeError(f"sov {' '.join(args)} failed: {proc.stderr}")


def _simulate_args(root: Path, seed: int) -> list[str]:
    """``sov simulate`` of ``sc{seed}.yaml``: 80 s at the fixed t0, into ``d{seed}.mcap``."""
    scenario, log = root / f"sc{seed}.yaml", root / f"d{seed}.mcap"
    return ["simulate", str(scenario), "--out", str(log), "--duration", "80", "--t0-ns", str(SIM_T0_NS), "-q"]


def make_datasets(root: Path, seeds: tuple[int, ...]) -> list[Path]:
    """Several drives, simulated in parallel processes."""
    root.mkdir(parents=True, exist_ok=True)
    procs = []
    for seed in seeds:
        (root / f"sc{seed}.yaml").write_text(SCENARIO.format(seed=seed))
        log = root / f"d{seed}.mcap"
        if not log.exists() and not (root / f"ds{seed}" / "manifest.json").exists():
            procs.append(subprocess.Popen(sov_cmd(*_simulate_args(root, seed)), stderr=subprocess.PIPE, text=True))
    for p in procs:
        _, err = p.communicate(timeout=300)
        if p.returncode:
            raise RuntimeError(f"sov simulate failed: {err}")
    return [make_dataset(root, seed) for seed in seeds]


def make_dataset(root: Path, seed: int) -> Path:
    """Simulate and align one drive (~365 pairs, 1 m keyframe spacing); reuse it if already made."""
    out = root / f"ds{seed}"
    if (out / "manifest.json").exists():
        return out
    root.mkdir(parents=True, exist_ok=True)
    (root / f"sc{seed}.yaml").write_text(SCENARIO.format(seed=seed))
    (root / "align.yaml").write_text(ALIGN)
    log = root / f"d{seed}.mcap"
    if not log.exists():
        _run(_simulate_args(root, seed))
    _run(
        [
            "align",
            str(log),
            "--out",
            str(out),
            "--length",
            str(LENGTH),
            "--keyframe-every",
            "1",
            "--config",
            str(root / "align.yaml"),
            "-q",
        ]
    )
    return out
