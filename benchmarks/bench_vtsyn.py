"""vtSyn throughput on this machine (CPU unless CUDA is present).

Prints:
  1. training samples/s of each stage (VAE, condition encoder, denoiser) for the `tiny` and
     `paper` configs: forward + backward + AdamW on batches of the config's shapes;
  2. data-loader images/s (PairBatches: draft decode, crop, resize, normalise; 0 and 2
     worker processes) beside a bare PIL decode + resize of the same JPEG files;
  3. tactile windows/s of the loader for data.target signal vs residual (the per-window template split);
  4. sampling windows/s: DDPM (all 1000 steps) vs DDIM (50 steps), untrained models of each config;
  5. the trainer end to end (``sov train``'s loop: loader, noise, AdamW, EMA, logging, checkpoints) on the
     dataset: samples/s and wall time of each stage of ``tiny`` with ``log_every: 20``, 4 epochs of the
     VAE and the denoiser.

``--part`` runs some of them (e.g. ``--part train fit`` for the training figures); run the script
with ``PYTHONPATH`` set to another checkout to compare two versions of the trainer on the same data.

The dataset is simulated once into benchmarks/out/ (default-scenario asphalt and gravel,
1280x720 camera like the default rig) unless --dataset is given.

Run: python benchmarks/bench_vtsyn.py [--dataset DIR] [--threads 2] [--steps 10] [--part train fit ...]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

from sovkit.alignment.dataset import PairedDataset
from sovkit.vtsyn.models.condition import ImageEncoder, LabelHead
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training.config import DataConfig, TrainerConfig, load_config
from sovkit.vtsyn.training.data import PairBatches, make_loader
from sovkit.vtsyn.training.objectives import Denoiser
from sovkit.vtsyn.training.transform import TactileTransform

OUT = Path(__file__).parent / "out"
LENGTH = {"tiny": 256, "paper": 1024}
SCENARIO = """
scenario: bench-vtsyn
seed: 3
route:
  - {road: asphalt, length: 120, lighting: day}
  - {road: gravel, length: 120, lighting: day}
speed:
  - {phase: accelerate, to: 8.0, accel: 4.0}
  - {phase: cruise, distance: 400}
camera: {width: 1280, height: 720, fps: 30}
"""


def dataset() -> Path:
    ds = OUT / "vtsyn-ds"
    if not (ds / "manifest.json").exists():
        OUT.mkdir(exist_ok=True)
        (OUT / "vtsyn.yaml").write_text(SCENARIO)
        log = OUT / "vtsyn.mcap"
        cli = [sys.executable, "-m", "sovkit.tools.cli"]
        if not log.exists():
            subprocess.run(
                [*cli, "simulate", str(OUT / "vtsyn.yaml"), "--out", str(log), "--duration", "40", "-q"], check=True
            )
        subprocess.run([*cli, "align", str(log), "--out", str(ds), "--keyframe-every", "1", "-q"], check=True)
    return ds


def timed(step: object, n: int, batch: int) -> float:
    """Samples/s of ``n`` calls of ``step`` after two warm-up calls."""
    for _ in range(2):
        step()  # type: ignore[operator]
    t0 = time.perf_counter()
    for _ in range(n):
        step()  # type: ignore[operator]
    return n * batch / (time.perf_counter() - t0)


def train_rates(cfg: TrainerConfig, length: int, n: int) -> dict[str, float]:
    out = {}
    vae = TactileVAE(cfg.vae)
    b = cfg.vae.train.batch_size
    x = torch.rand(b, 3, length) * 2 - 1
    opt = torch.optim.AdamW(vae.parameters())
    lz = length // vae.factor

    def vae_step() -> None:
        loss = vae.loss(x, torch.randn(b, cfg.vae.latent_channels, lz))
        opt.zero_grad()
        loss.backward()
        opt.step()

    out["vae"] = timed(vae_step, n, b)
    b = cfg.condition.train.batch_size
    head = LabelHead(ImageEncoder(cfg.condition.dim), 12)
    img, lab = torch.randn(b, 3, *cfg.data.image_size), torch.randint(0, 12, (b,))
    opt2 = torch.optim.AdamW(head.parameters())

    def cond_step() -> None:
        loss = head.loss(img, lab)
        opt2.zero_grad()
        loss.backward()
        opt2.step()

    out["condition"] = timed(cond_step, max(2, n // 2), b)
    b = cfg.diffusion.train.batch_size
    den, diff = Denoiser(cfg), GaussianDiffusion(cfg.diffusion.steps)
    z, f, v = torch.randn(b, cfg.vae.latent_channels, lz), torch.randn(b, cfg.condition.dim), torch.rand(b) * 10
    opt3 = torch.optim.AdamW(den.parameters())

    def diff_step() -> None:
        t = torch.randint(0, diff.steps, (b,))
        loss = diff.loss(lambda a, tt: den(a, tt, f, v), z, t, torch.randn_like(z))
        opt3.zero_grad()
        loss.backward()
        opt3.step()

    out["diffusion"] = timed(diff_step, n, b)
    return out


def loader_rates(ds: Path, size: tuple[int, int], crop: float) -> dict[str, float]:
    from PIL import Image

    base = PairedDataset(ds)
    files = [ds / r["image"] for r in base.rows[:256]]
    t0 = time.perf_counter()
    for p in files:
        with Image.open(p) as im:
            im.convert("RGB").resize(size[::-1], Image.Resampling.BILINEAR)
    out = {"bare PIL decode + resize": len(files) / (time.perf_counter() - t0)}
    pb = PairBatches(ds, None, tactile=True, images=True, crop_top=crop, image_size=size)
    for workers in (0, 2):
        loader = make_loader(pb, len(pb), 32, shuffle=False, workers=workers)
        t0, n = time.perf_counter(), 0
        for batch in loader:
            n += len(batch["image"])
            if n >= 256:
                break
        out[f"PairBatches, {workers} workers"] = n / (time.perf_counter() - t0)
    return out


def window_rates(ds: Path) -> dict[str, float]:
    """Tactile batches/s of PairBatches per ``data.target``: the whole window (signal) vs the road residual
    (road.npy when the dataset has it, else window minus its own synchronous average)."""
    out = {}
    for target in ("signal", "residual"):
        residual = target == "residual"
        transform = TactileTransform.fit(DataConfig(target=target), PairedDataset(ds, None))  # type: ignore[arg-type]
        pb = PairBatches(ds, None, tactile=True, images=False, transform=transform)
        loader = make_loader(pb, len(pb), 32, shuffle=False, workers=0)
        t0, n = time.perf_counter(), 0
        for batch in loader:
            n += len(batch["tactile"])
            if n >= 512:
                break
        road = "road.npy" if pb.base.road is not None else "own synchronous average"
        out["residual (" + road + ")" if residual else "signal"] = n / (time.perf_counter() - t0)
    return out


@torch.no_grad()
def sample_rates(cfg: TrainerConfig, length: int, batch: int) -> dict[str, float]:
    den = Denoiser(cfg).eval()
    diff = GaussianDiffusion(cfg.diffusion.steps)
    lz = length // TactileVAE(cfg.vae).factor
    f, v = torch.randn(batch, cfg.condition.dim), torch.rand(batch) * 10
    shape = (batch, cfg.vae.latent_channels, lz)
    out = {}
    for sampler, steps in (("ddpm", cfg.diffusion.steps), ("ddim", 50)):
        t0 = time.perf_counter()
        diff.sample(lambda x, t: den(x, t, f, v), shape, sampler, steps)
        out[f"{sampler} {steps} steps"] = batch / (time.perf_counter() - t0)
    return out


def fit_rates(ds: Path, epochs: int) -> dict[str, float]:
    """Samples/s of ``sov train``'s loop per stage (tiny, log_every 20, ``epochs`` of the VAE and the denoiser)."""
    import tempfile

    import yaml

    from sovkit.vtsyn.training.api import train
    from sovkit.vtsyn.training.config import packaged_config

    cfg = yaml.safe_load(packaged_config("tiny").read_text())
    for section in ("vae", "condition", "diffusion"):
        cfg[section]["train"]["log_every"] = 20
    cfg["vae"]["train"]["epochs"] = cfg["diffusion"]["train"]["epochs"] = epochs
    out: dict[str, float] = {}
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "tiny-bench.yaml"
        path.write_text(yaml.safe_dump(cfg))
        for stage in ("vae", "condition", "diffusion"):  # condition: one epoch, only because diffusion needs it
            t0 = time.perf_counter()
            r = train(stage, ds, str(path), Path(tmp) / "run", quiet=True)[stage]
            out[f"{stage} ({r['steps']} steps) samples/s"] = r["samples_per_s"]
            out[f"{stage} wall s"] = time.perf_counter() - t0
    return out


PARTS = ("train", "images", "windows", "sample", "fit")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dataset", type=Path)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--steps", type=int, default=10, help="timed training steps per stage")
    ap.add_argument("--fit-epochs", type=int, default=4, help="epochs of the VAE and the denoiser in part 'fit'")
    ap.add_argument("--part", nargs="+", choices=PARTS, default=list(PARTS), help="what to measure (default all)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    np.random.seed(0)
    print(f"torch {torch.__version__}, {args.threads} threads, device cpu, sovkit from {Path(sovkit_file()).parent}")
    for name in ("tiny", "paper") if "train" in args.part else ():
        cfg = load_config(name)[0]
        rates = train_rates(cfg, LENGTH[name], args.steps if name == "tiny" else max(2, args.steps // 3))
        print(f"train {name:5s} " + "  ".join(f"{k} {v:8.1f} samples/s" for k, v in rates.items()), flush=True)
    ds = args.dataset or dataset()
    for name in ("tiny", "paper") if "images" in args.part else ():
        d = load_config(name)[0].data
        rates = loader_rates(ds, d.image_size, d.crop_top)
        print(f"images {name:5s} {d.image_size}: " + "  ".join(f"{k} {v:7.1f}/s" for k, v in rates.items()), flush=True)
    if "windows" in args.part:
        rates = window_rates(ds)
        print("windows (data.target): " + "  ".join(f"{k} {v:7.1f}/s" for k, v in rates.items()), flush=True)
    for name in ("tiny", "paper") if "sample" in args.part else ():
        rates = sample_rates(load_config(name)[0], LENGTH[name], 16)
        print(
            f"sample {name:5s} (batch 16) " + "  ".join(f"{k} {v:8.2f} windows/s" for k, v in rates.items()), flush=True
        )
    if "fit" in args.part:
        rates = fit_rates(ds, args.fit_epochs)
        print("fit tiny (sov train loop): " + "  ".join(f"{k} {v:7.1f}" for k, v in rates.items()), flush=True)


def sovkit_file() -> str:
    import sovkit

    return str(sovkit.__file__)


if __name__ == "__main__":
    main()
