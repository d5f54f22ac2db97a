"""Alignment accuracy against simulator truth: RTK vs fused (wheel) odometry, and a GNSS outage.

Simulates one constant-speed asphalt drive per speed (2, 5, 10, 20 m/s; the scenarios of
tests/test_alignment_sim.py, long enough for ~150 m of cruise at 2 m/s) and prints, per speed
and odometry, the mean absolute error of the window start and end positions and the mean
correlation of the windows with the recorded samples placed at their true road positions,
per axis. Then a drive at 8 m/s with a 20 s GNSS outage: the share of the keyframes inside
the outage that keep their window (``odometry: wheel``) and their largest end error.

Run: python benchmarks/bench_accuracy.py [--seeds 1]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from sovkit.alignment.pipeline import LogAligner
from sovkit.alignment.windows import WindowParams
from sovkit.sim.accuracy import evaluate

SCENARIO = """
scenario: const-{v}
seed: {seed}
route:
  - {{road: asphalt, length: 3000, lighting: day}}
speed:
  - {{phase: accelerate, to: {v}.0, accel: 6.0}}
  - {{phase: cruise, distance: 2500}}
{extra}
camera: {{width: 64, height: 36, fps: 30}}
"""
OUTAGE = (20.0, 40.0)


def simulate(d: Path, name: str, text: str, seconds: float) -> Path:
    sc = Path(d) / f"{name}.yaml"
    sc.write_text(text)
    out = Path(d) / f"{name}.mcap"
    cmd = [sys.executable, "-m", "sovkit.tools.cli", "simulate", str(sc), "--out", str(out)]
    subprocess.run([*cmd, "--duration", str(seconds), "-q"], check=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=1, help="drives per speed (different noise)")
    args = ap.parse_args()
    print("| speed | odometry | windows | start MAE | end MAE | correlation radial / tangential / lateral |")
    print("| --- | --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as d:
        for v in (2, 5, 10, 20):
            logs = []
            for seed in range(args.seeds):
                seconds = max(150 / v + 12, 95.0 if v == 2 else 0.0)
                logs.append(
                    simulate(Path(d), f"v{v}-{seed}", SCENARIO.format(v=v, seed=v + 100 * seed, extra=""), seconds)
                )
            for mode in ("rtk", "fused"):
                rows = [evaluate(log, WindowParams(keyframe_every_m=2, odometry=mode)) for log in logs]
                n = sum(r["windows"] for r in rows)
                start = np.mean([r["start_mae_m"] for r in rows]) * 1000
                end = np.mean([r["end_mae_m"] for r in rows]) * 1000
                c = np.mean([r["corr_mean"] for r in rows], axis=0)
                print(
                    f"| {v} m/s | {mode} | {n} | {start:.1f} mm | {end:.1f} mm | {c[0]:.3f} / {c[1]:.3f} / {c[2]:.3f} |"
                )
        a, b = OUTAGE
        extra = f"gnss: {{quality: [{{start: {a}, end: {b}, fix: none}}]}}"
        log = simulate(
            Path(d), "outage", SCENARIO.format(v=8, seed=12, extra=extra).replace("accel: 6.0", "accel: 2.0"), 55
        )
        aligner = LogAligner(log, WindowParams())
        t_start = int(aligner.streams.tactile_t[0])
        last = b - 20.55 / 8.0  # windows that end inside the outage
        frames = (aligner.streams.frame_t[aligner.keys] - t_start) / 1e9
        inside = int(np.sum((frames >= a) & (frames < last)))
        for mode in ("rtk", "fused"):
            r = evaluate(log, WindowParams(odometry=mode))
            pw = r["per_window"]
            t0 = (np.array(pw["t0_ns"]) - t_start) / 1e9
            kept = (t0 >= a) & (t0 < last)
            err = np.abs(np.array(pw["end_err_m"])[kept])
            worst = f"{1000 * err.max():.1f} mm" if kept.any() else "-"
            print(
                f"20 s outage at 8 m/s, {mode}: {kept.sum()} of {inside} keyframes inside keep their window "
                f"({100 * kept.sum() / max(inside, 1):.0f} %), largest end error {worst}; rejected {r['rejected']}"
            )


if __name__ == "__main__":
    main()
