"""Online synesthesia on this machine: prediction latency, the speed it keeps its deadlines to, recorder CPU.

Prints:
  1. per config (tiny, paper; untrained weights: the time does not depend on them) and sampler/steps:
     the latency of one keyframe prediction (JPEG decode + ResNet18 condition + sampling + VAE decoder),
     median and p99, one torch thread, and the highest speed at which >= 95 % of predictions meet the
     deadline (lever arm + d_near) / v = 1.15 m / v of the default geometry: v95 = 1.15 m / p95;
  2. `sov record` of a `sov fake rig` at 10 m/s, without and with --predict (a tiny run trained here
     unless --run): the recorder process's CPU share (CPU s / wall s) and, with --predict, its deadline
     record (latencies measured inside the recorder, so with the devices, the writer and the fakes on
     the same cores).

Run: python benchmarks/bench_online.py [--run RUN] [--reps 30] [--record-s 20] [--device cpu]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch
import yaml
from PIL import Image

from sovkit.acquisition.reader import LogReader
from sovkit.vtsyn.live.model import LiveModel
from sovkit.vtsyn.models.condition import ImageEncoder
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.sampling.synthesizer import Synthesizer
from sovkit.vtsyn.training.config import load_config
from sovkit.vtsyn.training.objectives import Denoiser
from sovkit.vtsyn.training.transform import TactileTransform

OUT = Path(__file__).parent / "out" / "online"
LENGTH = {"tiny": 256, "paper": 1024}
REACH_M = 0.55 + 0.6  # default geometry: camera 1.9 m, wheel 1.35 m; d_near 0.6 m
SAMPLERS = {"tiny": [("ddim", 5), ("ddim", 10), ("ddim", 20), ("ddim", 50), ("ddpm", 1000)],
            "paper": [("ddim", 5), ("ddim", 10), ("ddim", 20), ("ddim", 50)]}  # fmt: skip
DRIVE = """
scenario: bench-online
seed: 31
route:
  - {road: asphalt, length: 150, lighting: day}
  - {road: gravel, length: 150, lighting: day}
  - {road: muddy, length: 150, lighting: day}
speed:
  - {phase: accelerate, to: 10.0, accel: 5.0}
  - {phase: cruise, distance: 500}
camera: {width: 1280, height: 720, fps: 30}
"""
LIVE = {"scenario": "bench-online-live", "seed": 32, "route": [{"road": "asphalt", "length": 200},
        {"road": "gravel", "length": 200}], "speed": [{"phase": "accelerate", "to": 10.0, "accel": 5.0},
        {"phase": "cruise", "duration": 120}], "camera": {"width": 1280, "height": 720, "fps": 30}}  # fmt: skip


def sov(*args: str) -> list[str]:
    return [sys.executable, "-m", "sovkit.tools.cli", *args]


def untrained(config: str, device: str) -> Synthesizer:
    """A Synthesizer of the config's shapes with random weights."""
    cfg = load_config(config)[0]
    dev = torch.device(device)
    vae = TactileVAE(cfg.vae).to(dev).eval()
    dc = cfg.diffusion
    cz = cfg.vae.latent_channels
    transform = TactileTransform.from_state({"scale": [1.0, 1.0, 1.0], "wheel_radius": cfg.data.wheel_radius_m})
    return Synthesizer(cfg, vae, ImageEncoder(cfg.condition.dim).to(dev).eval(), Denoiser(cfg).to(dev).eval(),
                       GaussianDiffusion(dc.steps, dc.beta_start, dc.beta_end, dc.sigma).to(dev), transform,
                       torch.zeros(cz, device=dev), torch.ones(cz, device=dev), LENGTH[config], dev)  # fmt: skip


def camera_jpeg() -> bytes:
    """A 1280x720 JPEG with texture (decode time like a road frame's)."""
    rng = np.random.default_rng(0)
    img = (rng.random((720, 1280, 3)) * 40 + np.linspace(60, 200, 720)[:, None, None]).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, "JPEG", quality=85)
    return buf.getvalue()


def latencies(model: LiveModel, jpeg: bytes, reps: int) -> np.ndarray:
    model.predict(jpeg, 10.0)  # first-call allocations
    out = []
    for i in range(reps):
        t = time.perf_counter()
        model.predict(jpeg, 10.0, seed=i)
        out.append((time.perf_counter() - t) * 1e3)
    return np.asarray(out)


def latency_table(reps: int, device: str) -> list[dict[str, object]]:
    jpeg, rows = camera_jpeg(), []
    for config, samplers in SAMPLERS.items():
        synth = untrained(config, device)
        for sampler, steps in samplers:
            n = max(3, reps // 10) if steps >= 1000 or (config == "paper" and steps >= 20) else reps
            lat = latencies(LiveModel(synth, config, sampler=sampler, steps=steps), jpeg, n)
            p95 = float(np.percentile(lat, 95))
            rows.append({"config": config, "sampler": f"{sampler} {steps}", "n": n, "median_ms": float(np.median(lat)),
                         "p99_ms": float(np.percentile(lat, 99)), "v95_mps": REACH_M / (p95 / 1e3)})  # fmt: skip
            r = rows[-1]
            print(f"{config:6s} {r['sampler']:10s} n={n:3d}  median {r['median_ms']:7.1f} ms  p99 {r['p99_ms']:7.1f} ms"
                  f"  >=95 % on time up to {r['v95_mps']:6.1f} m/s", flush=True)  # fmt: skip
    return rows


def train_run() -> Path:
    """A tiny run on a simulated 10 m/s drive (cached in benchmarks/out/online)."""
    run = OUT / "run"
    if (run / "checkpoints" / "diffusion.pt").exists():
        return run
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "drive.yaml").write_text(DRIVE)
    (OUT / "align.yaml").write_text("split: {by: drive, val: 0.0, test: 0.0}\n")
    if not (OUT / "drive.mcap").exists():
        subprocess.run(sov("simulate", str(OUT / "drive.yaml"), "--out", str(OUT / "drive.mcap"), "-q"), check=True)
    if not (OUT / "ds" / "manifest.json").exists():
        subprocess.run(sov("align", str(OUT / "drive.mcap"), "--out", str(OUT / "ds"), "--length", "256",
                           "--keyframe-every", "1", "--odometry", "rtk", "--config", str(OUT / "align.yaml"), "-q"),
                       check=True)  # fmt: skip
    subprocess.run(sov("train", "all", str(OUT / "ds"), "--config", "tiny", "--out", str(run), "-q"), check=True)
    return run


def record(name: str, seconds: float, extra: list[str]) -> dict[str, object]:
    """Record the fake rig; the recorder's CPU seconds (rusage of the child) over its wall time."""
    tmp = OUT / name
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    (tmp / "live.yaml").write_text(yaml.safe_dump(LIVE))
    fake = subprocess.Popen(sov("fake", "rig", str(tmp / "live.yaml"), "--rig-out", str(tmp / "rig.yaml"), "--lead",
                                "0.2", "--seconds", str(seconds + 40)), stderr=subprocess.DEVNULL)  # fmt: skip
    while not (tmp / "rig.yaml").exists():
        time.sleep(0.05)
    t = time.monotonic()
    rec = subprocess.Popen(sov("record", str(tmp / "rig.yaml"), "--out", str(tmp / "rec.mcap"), "--duration",
                               str(seconds), "-q", *extra))  # fmt: skip
    _, status, usage = os.wait4(rec.pid, 0)
    wall = time.monotonic() - t
    fake.send_signal(signal.SIGTERM)
    fake.wait()
    r = LogReader(tmp / "rec.mcap")
    for _ in r.messages(["/diagnostics"]):
        pass
    devices = json.loads(r.contents.metadata["sov_session_summary"]["devices"])
    cpu = usage.ru_utime + usage.ru_stime
    return {"exit": os.waitstatus_to_exitcode(status), "cpu_s": cpu, "wall_s": wall, "share": cpu / wall,
            "dropped": devices["recorder"]["dropped"], "vtsyn": devices.get("vtsyn", {})}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", help="a tiny `sov train all` run (default: trained into benchmarks/out/online)")
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--record-s", type=float, default=20.0)
    ap.add_argument("--steps", type=int, nargs="+", default=[5, 10], help="DDIM steps of the recorder runs")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--skip-record", action="store_true")
    ap.add_argument("--skip-latency", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(1)
    print(f"# prediction latency per keyframe ({args.device}, 1 torch thread, {os.cpu_count()} cores)", flush=True)
    if not args.skip_latency:
        latency_table(args.reps, args.device)
    if args.skip_record:
        return
    run = Path(args.run) if args.run else train_run()
    print(f"# sov record of sov fake rig at 10 m/s, {args.record_s:.0f} s, 1280x720 camera", flush=True)
    plain = record("plain", args.record_s, [])
    share0 = float(plain["share"])
    print(f"without --predict      exit {plain['exit']}  recorder CPU {plain['cpu_s']:.1f} s / {plain['wall_s']:.1f} s"
          f" = {100 * share0:.0f} % of one core, writer queue drops {plain['dropped']}", flush=True)  # fmt: skip
    for steps in args.steps:
        live = record(f"live{steps}", args.record_s, ["--predict", str(run), "--steps", str(steps), "--device",
                                                      args.device])  # fmt: skip
        v = live["vtsyn"]
        assert isinstance(v, dict)
        moving = int(v["keyframes"]) - int(v["skipped_slow"])
        print(f"--predict (ddim {steps:2d})   exit {live['exit']}  recorder + model CPU {live['cpu_s']:.1f} s / "
              f"{live['wall_s']:.1f} s = {100 * float(live['share']):.0f} % of one core (added "
              f"{100 * (float(live['share']) - share0):.0f} %), writer queue drops {live['dropped']}")  # fmt: skip
        print(f"    keyframes {moving} (moving), predicted {v['predictions']}, on time {v['deadlines_met']} "
              f"({100 * int(v['deadlines_met']) / max(moving, 1):.0f} %), skipped busy {v['skipped_busy']} late "
              f"{v['skipped_late']}; latency from t0 median {v['latency_ms_median']} ms, p99 {v['latency_ms_p99']} ms;"
              f" model compute median {v['compute_ms_median']} ms", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
