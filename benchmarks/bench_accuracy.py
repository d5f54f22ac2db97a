"""Alignment accuracy against simulator truth at 5, 10 and 20 m/s (the README table).

Simulates one constant-speed asphalt drive per speed (the scenarios of
tests/test_alignment_sim.py) and prints, per speed, the mean absolute error of the window
start and end positions and the mean correlation of the windows with the true
tactile-vs-distance signal, per axis.

Run: python benchmarks/bench_accuracy.py [--seeds 1]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from sovkit.alignment.accuracy import evaluate
from sovkit.alignment.windows import WindowParams

SCENARIO = """
scenario: const-{v}
seed: {seed}
route:
  - {{road: asphalt, length: 2000, lighting: day}}
speed:
  - {{phase: accelerate, to: {v}.0, accel: 6.0}}
  - {{phase: cruise, distance: 1500}}
camera: {{width: 64, height: 36, fps: 30}}
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=1, help="drives per speed (different noise)")
    args = ap.parse_args()
    print("| speed | windows | start MAE | end MAE | correlation radial / tangential / lateral (mean over windows) |")
    print("| --- | --- | --- | --- | --- |")
    with tempfile.TemporaryDirectory() as d:
        for v in (5, 10, 20):
            rows = []
            for seed in range(args.seeds):
                sc = Path(d) / f"v{v}-{seed}.yaml"
                sc.write_text(SCENARIO.format(v=v, seed=v + 100 * seed))
                out = Path(d) / f"v{v}-{seed}.mcap"
                subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "sovkit.tools.cli",
                        "simulate",
                        str(sc),
                        "--out",
                        str(out),
                        "--duration",
                        str(150 / v + 12),
                        "-q",
                    ],
                    check=True,
                )
                rows.append(evaluate(out, WindowParams(keyframe_every_m=2)))
            n = sum(r["windows"] for r in rows)
            start = np.mean([r["start_mae_m"] for r in rows]) * 1000
            end = np.mean([r["end_mae_m"] for r in rows]) * 1000
            corr = np.mean([r["corr_mean"] for r in rows], axis=0)
            print(f"| {v} m/s | {n} | {start:.1f} mm | {end:.1f} mm | {corr[0]:.3f} / {corr[1]:.3f} / {corr[2]:.3f} |")


if __name__ == "__main__":
    main()
