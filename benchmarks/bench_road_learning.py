"""Where vtSyn loses the road (issue 28): band power and road-classifier accuracy along the chain.

A simulated drive at one constant speed (8 m/s) over three roads far apart in roughness
(asphalt, dirt, muddy), aligned with ``--channels both`` (1024-point windows, 1 m keyframes),
split per road (first 70 % train, 20 m gap, rest test), trained with ``sov train all``. Per
road (test split) it prints lateral and radial power in rfft bins 200-500, and the accuracy of
a nearest-centroid road classifier (eval/bands.py: log band powers) fitted on real train windows, on:
(a) real test windows, (b) VAE reconstructions of them, (c) samples with the true condition,
(d) samples with shuffled conditions; and (e) the condition encoder's road accuracy on the
test images (nearest centroid on its features, fitted on the train images).

With --predict it also runs ``sov predict`` (the online LiveModel) over the drive and prints the
predictions' lateral band power per road.

Run: python benchmarks/bench_road_learning.py [--road-m 200|500] [--config tiny] [--out DIR] [--retrain]
     [--predict]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch

from sovkit.alignment.dataset import PairedDataset
from sovkit.vtsyn.eval.bands import BandClassifier, band_power
from sovkit.vtsyn.sampling.synthesizer import Synthesizer
from sovkit.vtsyn.training.config import load_config
from sovkit.vtsyn.training.transform import speeds_of

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.eval_data: the per-road split
F = npt.NDArray[np.float64]
ROADS = ("asphalt", "dirt", "muddy")
BAND = (200, 500)  # rfft bins of the 1024-point window: 10-26 cycles/m
SCENARIO = """
scenario: road-learning
seed: 11
route:
  - {{road: asphalt, length: {m}, lighting: day}}
  - {{road: dirt, length: {m}, lighting: day}}
  - {{road: muddy, length: {m}, lighting: day}}
speed:
  - {{phase: stop, duration: 1}}
  - {{phase: accelerate, to: 8.0, accel: 4.0}}
  - {{phase: cruise, distance: {total}}}
  - {{phase: stop, duration: 1}}
camera: {{width: 160, height: 90, fps: 30}}
"""


def sov(*args: str) -> None:
    subprocess.run([sys.executable, "-m", "sovkit.tools.cli", *args], check=True)


def make_dataset(out: Path, road_m: int) -> Path:
    ds = out / f"ds{road_m}"
    if (ds / "manifest.json").exists():
        return ds
    out.mkdir(parents=True, exist_ok=True)
    (out / f"sc{road_m}.yaml").write_text(SCENARIO.format(m=road_m, total=3 * road_m))
    log = out / f"drive{road_m}.mcap"
    sov("simulate", str(out / f"sc{road_m}.yaml"), "--out", str(log), "-q")
    sov("align", str(log), "--out", str(ds), "--channels", "both", "--keyframe-every", "1", "-q")
    from tests.eval_data import resplit

    resplit(ds, train=0.7)  # per road: first 70 % train, a 20 m gap, the rest test
    return ds


def centroid_accuracy(ftrain: F, ytrain: list[str], ftest: F, ytest: list[str]) -> dict[str, float]:
    """Per-road accuracy of a nearest centroid on standardised features (the encoder probe)."""
    mu, sd = ftrain.mean(0), ftrain.std(0) + 1e-9
    classes = sorted(set(ytrain))
    cen = np.stack([((ftrain - mu) / sd)[np.asarray(ytrain) == c].mean(0) for c in classes])
    pred = np.asarray(classes)[((((ftest - mu) / sd)[:, None] - cen[None]) ** 2).sum(-1).argmin(1)]
    y = np.asarray(ytest)
    return {r: float((pred[y == r] == r).mean()) for r in ROADS}


def split(ds: Path, name: str) -> tuple[PairedDataset, list[dict[str, object]]]:
    d = PairedDataset(ds, name)
    return d, [d.rows[j] for j in d.indices]


def online(run: Path, log: Path, out: Path) -> dict[str, list[float]]:
    """``sov predict`` over the drive: per road, the lateral P200-500 of each predicted window."""
    from sovkit.acquisition.reader import LogReader
    from sovkit.schemas.registry import decoder

    pred_mcap = out / f"predicted-{run.name}.mcap"
    pred_mcap.unlink(missing_ok=True)
    sov("predict", str(log), "--run", str(run), "--out", str(pred_mcap), "--every-m", "4", "-q")
    dec_p, dec_s = decoder("sov_msgs/msg/TactilePrediction"), decoder("sov_msgs/msg/PredictionScore")
    windows, roads = {}, {}
    for ch, m in LogReader(pred_mcap).messages():
        if ch.topic in ("/vtsyn/predicted", "/vtsyn/score"):
            msg = (dec_p if ch.topic == "/vtsyn/predicted" else dec_s)(m.data)
            t = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
            if ch.topic == "/vtsyn/predicted":
                windows[t] = np.asarray(msg.window, np.float32).reshape(3, int(msg.length))
            else:
                roads[t] = str(msg.road_type)
    per: dict[str, list[float]] = {r: [] for r in ROADS}
    for t, w in windows.items():
        if roads.get(t) in per:
            per[roads[t]].append(float(band_power(w[None], *BAND)[0, 2]))
    return per


def figure(png: Path, views: dict[str, npt.NDArray[np.float32]], roads: list[str], target: str) -> None:
    """Per road: one real and one synthetic window (radial, lateral) over the 0.6-20 m range, and the
    mean lateral |rfft| of real, conditional and shuffled-condition windows."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    y = np.asarray(roads)
    n = views["real"].shape[-1]
    s = np.linspace(0.6, 20.0, n)
    fig, ax = plt.subplots(len(ROADS), 3, figsize=(15, 3.2 * len(ROADS)), squeeze=False)
    for i, r in enumerate(ROADS):
        k = int(np.flatnonzero(y == r)[0])
        for j, ch in ((0, 0), (1, 2)):
            ax[i, j].plot(s, views["real"][k, ch], lw=0.6, label="real")
            ax[i, j].plot(s, views["cond"][k, ch], lw=0.6, alpha=0.8, label=f"vtSyn ({target})")
            ax[i, j].set_title(f"{r}: {'radial' if ch == 0 else 'lateral'} (m/s²)")
            ax[i, j].set_xlabel("distance ahead of the camera (m)")
        for view in ("real", "cond", "shuffled"):
            w = views[view][y == r, 2]
            spec = np.abs(np.fft.rfft(w - w.mean(-1, keepdims=True), axis=-1)).mean(0)[1:]  # bin 0: the mean
            ax[i, 2].semilogy(np.arange(1, len(spec) + 1) / 19.4, spec, lw=0.7, label=view)
        ax[i, 2].set_title(f"{r}: lateral mean |rfft|")
        ax[i, 2].set_xlabel("cycles per metre")
        ax[i, 0].legend(fontsize=8)
        ax[i, 2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(png, dpi=90)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--road-m", type=int, default=200, help="metres per road (the issue: 500)")
    ap.add_argument("--config", default="tiny")
    ap.add_argument("--out", type=Path, default=Path(__file__).parent / "out" / "road")
    ap.add_argument("--retrain", action="store_true")
    ap.add_argument("--predict", action="store_true", help="also `sov predict` the drive (the online path)")
    args = ap.parse_args()
    torch.set_num_threads(1)
    ds = make_dataset(args.out, args.road_m)
    cfg_name = Path(args.config).stem
    run = args.out / f"run-{cfg_name}-{args.road_m}"
    if args.retrain or not (run / "checkpoints" / "diffusion.pt").exists():
        t = time.perf_counter()
        sov("train", "all", str(ds), "--config", args.config, "--out", str(run), "-q")
        print(f"training ({args.config}): {time.perf_counter() - t:.1f} s")
    syn = Synthesizer.from_run(run)
    tr, trows = split(ds, "train")
    te, rows = split(ds, "test")
    real_tr = np.asarray(tr.tactile[tr.indices], dtype=np.float32)
    real = np.asarray(te.tactile[te.indices], dtype=np.float32)
    road_te = None if te.road is None else np.asarray(te.road[te.indices], dtype=np.float32)
    roads, roads_tr = [str(r["road_type"]) for r in rows], [str(r["road_type"]) for r in trows]
    speed = torch.from_numpy(speeds_of(rows))  # the condition speed (at each keyframe's exposure)
    clf = BandClassifier(real_tr, roads_tr)
    feats = syn.features([ds / str(r["image"]) for r in rows])
    feats_tr = syn.features([ds / str(r["image"]) for r in trows])
    perm = torch.randperm(len(rows), generator=torch.Generator().manual_seed(0))
    views = {
        "real": real,
        "recon": syn.reconstruct(real, speed.numpy(), road_te),
        "cond": syn.generate(feats, speed, seed=1),
        "shuffled": syn.generate(feats[perm], speed[perm], seed=1),
    }
    probe = centroid_accuracy(feats_tr.numpy().astype(np.float64), roads_tr, feats.numpy().astype(np.float64), roads)
    print(f"{args.config}, {args.road_m} m per road, {len(trows)} train / {len(rows)} test pairs, mode {syn.target}")
    print("| view | road | radial mean/RMS | lateral RMS | lateral P200-500 | radial P200-500 | road clf acc |")
    print("| --- | --- | --- | --- | --- | --- | --- |")
    y = np.asarray(roads)
    for view, w in views.items():
        pred, bp = np.asarray(clf.predict(w)), band_power(w, *BAND)
        for r in ROADS:
            m = y == r
            print(
                f"| {view} | {r} | {w[m, 0].mean():.1f}/{w[m, 0].std(-1).mean():.1f} | {w[m, 2].std(-1).mean():.2f} "
                f"| {bp[m, 2].mean():.0f} | {bp[m, 0].mean():.0f} | {(pred[m] == r).mean():.2f} |"
            )
        print(f"| {view} | all | | | | | {(pred == y).mean():.2f} |")
    print("| encoder probe (e) | " + " | ".join(f"{r} {probe[r]:.2f}" for r in ROADS) + " | | | | |")
    print(f"chance {1 / len(ROADS):.2f}; config {load_config(args.config)[0].name}")
    png = args.out / f"road-{cfg_name}-{args.road_m}-{syn.target}.png"
    figure(png, views, roads, syn.target)
    print(f"figure: {png}")
    if args.predict:
        per = online(run, args.out / f"drive{args.road_m}.mcap", args.out)
        print("sov predict (whole drive, every 4 m): lateral P200-500 per road, median [n]: "
              + ", ".join(f"{r} {np.median(v):.0f} [{len(v)}]" for r, v in per.items() if v))  # fmt: skip


if __name__ == "__main__":
    main()
