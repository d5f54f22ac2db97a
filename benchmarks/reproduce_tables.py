"""A CPU-scale reproduction of the paper's Tables II-III (issue 29, item 7), reported whatever it shows.

Simulates DRIVES drives over the six road types (every drive all six, in a rotated order, at its
own cruise speed; even drives by day, odd ones by night), aligns them into one dataset
(keyframes every 2 m, 512-point windows), holds out whole drives for the test split (one by day,
one by night), trains vtSyn, the road-type classifier and the three baselines at the ``small``
size (``sovkit/vtsyn/configs/small.yaml``, ``baselines/configs/small.yaml``), and runs
``sov evaluate`` with the simple baselines (intervals resample 60 m stretches of the test
drives). Writes OUT/evaluation/{report.md, results.json, table*.md, figures} and
OUT/reproduction.md (the tables, which models beat which with non-overlapping intervals, wall
times, and with ``diagnose`` where along the chain vtSyn loses the road). Each stage is skipped
when its output exists, so a rerun continues.

Run: python benchmarks/reproduce_tables.py [--out DIR] [--drives 8] [--road-m 120] [--config small]
     [--jobs 2] [--stages data,train,evaluate,diagnose]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROADS = ("asphalt", "cement", "brick", "dirt", "gravel", "muddy")
SPEEDS = (8.0, 10.0, 7.0, 11.0, 9.0, 12.0, 8.5, 9.5, 10.5, 7.5)  # cruise speed of drive k (m/s)
SCENARIO = """scenario: reproduce-{k}
seed: {seed}
route:
{route}
speed:
  - {{phase: stop, duration: 1}}
  - {{phase: accelerate, to: {v}, accel: 2.0}}
  - {{phase: cruise, distance: {dist}}}
  - {{phase: stop, duration: 1}}
camera: {{width: 160, height: 90, fps: 30}}
"""


def sov(*args: str, log: Path | None = None) -> float:
    """Run ``sov ARGS``; returns its wall time (s). Output goes to ``log`` when given."""
    t0 = time.perf_counter()
    with open(log, "a") if log else open(os.devnull, "w") as sink:
        subprocess.run([sys.executable, "-m", "sovkit.tools.cli", *args], check=True, stdout=sink,
                       stderr=subprocess.STDOUT if log else None)  # fmt: skip
    return time.perf_counter() - t0


def held_out(drives: int) -> list[int]:
    """Test drives: one by day and one by night, at speeds inside the train drives' range."""
    day = [k for k in range(drives) if k % 2 == 0]
    night = [k for k in range(drives) if k % 2 == 1]
    mid = lambda ks: sorted(ks, key=lambda k: abs(SPEEDS[k % len(SPEEDS)] - 9.5))[0]  # noqa: E731
    return sorted({mid(day), mid(night)})


def scenario(k: int, road_m: float) -> str:
    order = ROADS[k % 6 :] + ROADS[: k % 6]
    light = "day" if k % 2 == 0 else "night"
    route = "\n".join(f"  - {{road: {r}, length: {road_m:g}, lighting: {light}}}" for r in order)
    return SCENARIO.format(k=k, seed=100 + k, route=route, v=SPEEDS[k % len(SPEEDS)], dist=6 * road_m)


def make_data(out: Path, drives: int, road_m: float, jobs: int) -> tuple[Path, float]:
    ds = out / "dataset"
    if (ds / "manifest.json").exists():
        return ds, 0.0
    t0 = time.perf_counter()
    (out / "drives").mkdir(parents=True, exist_ok=True)
    procs: list[subprocess.Popen[bytes]] = []
    logs = []
    for k in range(drives):
        sc, log = out / "drives" / f"d{k}.yaml", out / "drives" / f"d{k}.mcap"
        sc.write_text(scenario(k, road_m))
        logs.append(log)
        if log.exists():
            continue
        while len([p for p in procs if p.poll() is None]) >= jobs:
            time.sleep(0.5)
        procs.append(subprocess.Popen([sys.executable, "-m", "sovkit.tools.cli", "simulate", str(sc), "--out",
                                       str(log), "-q"]))  # fmt: skip
    for p in procs:
        if p.wait():
            raise SystemExit("sov simulate failed")
    sov("align", *map(str, logs), "--out", str(ds), "--length", "512", "--keyframe-every", "2", "-j", str(jobs), "-q")
    resplit(ds, [logs[k].name for k in held_out(drives)])
    return ds, time.perf_counter() - t0


def resplit(ds: Path, test_logs: list[str]) -> None:
    """Whole drives as the split unit: the held-out logs are ``test``, every other one ``train``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(ds / "index.parquet")
    rows = table.to_pylist()
    for r in rows:
        r["split"] = "test" if r["source"] in test_logs else "train"
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), ds / "index.parquet")


def train(out: Path, ds: Path, config: str, log: Path) -> dict[str, float]:
    times: dict[str, float] = {}
    runs = out / "runs"
    steps = [
        ("vtsyn", ["train", "all", str(ds), "--config", config, "--out", str(runs / "vtsyn"), "-q"]),
        ("classifier", ["train", "classifier", str(ds), "--config", config, "--out", str(runs / "clf"), "-q"]),
    ]
    for kind in ("cgan", "cvae", "diffwave"):
        steps.append((kind, ["train", kind, str(ds), "--config", config, "--out", str(runs / kind),
                             "--condition-from", str(runs / "vtsyn"), "-q"]))  # fmt: skip
    for name, args in steps:
        done = runs / ("clf" if name == "classifier" else name) / "run.json"
        if done.exists() and json.loads(done.read_text()).get("finished"):
            continue
        if done.exists():
            args.append("--resume")
        times[name] = sov(*args, log=log)
        print(f"  trained {name}: {times[name] / 60:.1f} min", flush=True)
    return times


def evaluate(out: Path, ds: Path, config: str, log: Path) -> float:
    ev = out / "evaluation"
    if (ev / "results.json").exists():
        return 0.0
    runs = out / "runs"
    return sov("evaluate", *(str(runs / k) for k in ("vtsyn", "cgan", "cvae", "diffwave")), str(ds), "--classifier",
               str(runs / "clf"), "--config", config, "--out", str(ev), "--block-m", "60", "--bootstrap", "200",
               "--threads", "2", "-q", log=log)  # fmt: skip


def diagnose(out: Path, ds_root: Path, seed: int = 0) -> dict[str, Any]:
    """Where vtSyn loses the road: the real-trained CNN's accuracy on the real test windows after each
    part of the chain (VAE reconstruction, samples with DDIM 50 / DDPM 1000, guidance 2), and the condition
    encoder's own road accuracy (nearest centroid on its features, train -> test)."""
    import numpy as np
    import torch

    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.eval.classifier import apply
    from sovkit.vtsyn.eval.downstream import load_classifier
    from sovkit.vtsyn.sampling.synthesizer import Synthesizer
    from sovkit.vtsyn.training.transform import speeds_of

    path = out / "diagnose.json"
    if path.exists():
        return dict(json.loads(path.read_text()))
    torch.set_num_threads(2)
    clf, classes = load_classifier(out / "runs" / "clf")
    syn = Synthesizer.from_run(out / "runs" / "vtsyn")
    te, tr = PairedDataset(ds_root, "test"), PairedDataset(ds_root, "train")
    rows, trows = [te.rows[j] for j in te.indices], [tr.rows[j] for j in tr.indices]
    real = np.asarray(te.tactile[np.asarray(te.indices)], np.float32)
    road = None if te.road is None else np.asarray(te.road[np.asarray(te.indices)], np.float32)
    y = np.asarray([classes.index(r["road_type"]) for r in rows])
    v = speeds_of(rows)

    def acc(w: np.ndarray) -> float:
        return round(float((apply(clf, w)[0] == y).mean()), 4)

    f_te = syn.features([ds_root / str(r["image"]) for r in rows])
    f_tr = syn.features([ds_root / str(r["image"]) for r in trows]).numpy()
    lab_tr = np.asarray([r["road_type"] for r in trows])
    mu, sd = f_tr.mean(0), f_tr.std(0) + 1e-6
    cen = np.stack([((f_tr - mu) / sd)[lab_tr == c].mean(0) for c in classes])
    near = (((f_te.numpy() - mu) / sd)[:, None] - cen[None]) ** 2
    out_d: dict[str, Any] = {
        "real windows": acc(real),
        "VAE reconstruction (latent mean, true template)": acc(syn.reconstruct(real, v, road)),
        "condition encoder, nearest centroid on its features": round(float((near.sum(-1).argmin(1) == y).mean()), 4),
    }
    speed = torch.from_numpy(v)
    t0 = time.perf_counter()
    for name, kw in (("samples, DDIM 50 eta 1 (the config)", {}),
                     ("samples, DDIM 50 eta 1, guidance 2", {"guidance": 2.0}),
                     ("samples, DDPM 1000 (Eq. 12)", {"sampler": "ddpm", "steps": 1000})):  # fmt: skip
        out_d[name] = acc(syn.generate(f_te, speed, seed=seed, **kw))
        print(f"  {name}: {out_d[name]} ({time.perf_counter() - t0:.0f} s)", flush=True)
    path.write_text(json.dumps(out_d, indent=2))
    return out_d


def verdicts(results: dict[str, Any]) -> list[str]:
    """Which model beats which with non-overlapping 95% intervals, per figure (all roads)."""
    better = {"rmse": -1, "rmse_norm": -1, "fid": -1, "freq_ssim": 1}
    lines = []
    models = results["models"]
    for metric, sign in better.items():
        est = {n: m["table2"]["all"][metric] for n, m in models.items()}
        lines += _pairs(metric, est, sign)
    for table in ("table3", "table3_tstr"):
        est = {n: m[table]["accuracy"] for n, m in models.items() if m.get(table)}
        lines += _pairs(f"{table} accuracy", est, 1)
    return lines


def _pairs(metric: str, est: dict[str, dict[str, Any]], sign: int) -> list[str]:
    out = []
    names = [n for n, e in est.items() if e.get("low") is not None]
    for a in names:
        up = [b for b in names if b != a and est[a]["low"] > est[b]["high"]]
        down = [b for b in names if b != a and est[a]["high"] < est[b]["low"]]
        beats = up if sign > 0 else down
        if beats:
            out.append(f"- {metric}: **{a}** beats {', '.join(beats)}")
    return out


def report(
    out: Path,
    results: dict[str, Any],
    times: dict[str, float],
    args: argparse.Namespace,
    diag: dict[str, Any] | None = None,
) -> Path:
    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.eval.tables import table_three_markdown, table_three_tstr_markdown, table_two_markdown

    ds = PairedDataset(out / "dataset")
    n = {s: sum(1 for r in ds.rows if r["split"] == s) for s in ("train", "test")}
    r = results["real_classifier"]
    text = [
        "# CPU-scale reproduction of Tables II-III",
        "",
        (
            f"{args.drives} simulated drives x 6 road types x {args.road_m:g} m ({n['train']} train / {n['test']} "
            f"test windows; test = drives {held_out(args.drives)} held out whole), config `{args.config}`, "
            f"{results['intervals']['units']} units ({results['intervals']['unit']}) resampled for the intervals."
        ),
        "",
        "Wall time (this machine): " + ", ".join(f"{k} {v / 60:.1f} min" for k, v in times.items()),
        "",
        "## Table II (all roads and per road type)",
        "",
        table_two_markdown(results),
        "",
        "## Table III, the paper's protocol (CNN trained on real windows classifies the synthetic ones)",
        "",
        f"Chance {r['chance_rate']:.3f}, majority class {r['majority_rate']:.3f}.",
        "",
        table_three_markdown(results),
        "",
        "## Table III, train on synthetic / test on real",
        "",
        table_three_tstr_markdown(results),
        "",
        "## Non-overlapping intervals",
        "",
        *(verdicts(results) or ["- none: every pair of intervals overlaps"]),
        "",
    ]
    if diag:
        text += ["## Where vtSyn loses the road", "",
                 "Accuracy of the CNN trained on real windows (chance 1/6) on the test split, along the chain:", "",
                 "| windows | accuracy |", "|---|---|",
                 *(f"| {k} | {v:.3f} |" for k, v in diag.items()), ""]  # fmt: skip
    path = out / "reproduction.md"
    path.write_text("\n".join(text))
    return path


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("reproduction"))
    ap.add_argument("--drives", type=int, default=8)
    ap.add_argument("--road-m", type=float, default=120.0)
    ap.add_argument("--config", default="small")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--stages", default="data,train,evaluate,diagnose")
    args = ap.parse_args()
    stages = set(args.stages.split(","))
    args.out.mkdir(parents=True, exist_ok=True)
    log = args.out / "log.txt"
    timing_file = args.out / "times.json"
    times: dict[str, float] = json.loads(timing_file.read_text()) if timing_file.exists() else {}
    t0 = time.perf_counter()
    if "data" in stages:
        ds, dt = make_data(args.out, args.drives, args.road_m, args.jobs)
        times["simulate+align"] = times.get("simulate+align", 0.0) + dt
        print(f"dataset {ds} ({dt / 60:.1f} min)", flush=True)
        timing_file.write_text(json.dumps(times))
    ds = args.out / "dataset"
    if "train" in stages:
        for k, v in train(args.out, ds, args.config, log).items():
            times[k] = times.get(k, 0.0) + v
            timing_file.write_text(json.dumps(times))
    if "evaluate" in stages:
        dt = evaluate(args.out, ds, args.config, log)
        times["evaluate"] = times.get("evaluate", 0.0) + dt
        timing_file.write_text(json.dumps(times))
        results = json.loads((args.out / "evaluation" / "results.json").read_text())
        diag = diagnose(args.out, ds) if "diagnose" in stages else None
        path = report(args.out, results, times, args, diag)
        print(path.read_text())
    print(f"this invocation: {(time.perf_counter() - t0) / 60:.1f} min; all stages: "
          f"{sum(times.values()) / 60:.1f} min")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
