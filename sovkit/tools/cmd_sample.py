"""``sov sample RUN --images IMG... | --dataset DATASET [--split test] --out DIR``."""

from __future__ import annotations

import argparse
from pathlib import Path

from sovkit.errors import ConfigError
from sovkit.vtsyn.runtime import pick_device, require_torch, speed_tensor


def run(args: argparse.Namespace) -> int:
    """Synthesise tactile windows for images (with a speed) or a dataset split."""
    require_torch("sov sample", ("torch", "torchvision", "pyarrow", "matplotlib", "PIL"))
    import numpy as np

    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.sampling.samples import plot_samples, write_samples
    from sovkit.vtsyn.sampling.synthesizer import Synthesizer

    if bool(args.images) == bool(args.dataset):
        raise ConfigError("give either --images or --dataset")
    syn = Synthesizer.from_run(args.run, pick_device(args.device))
    sc = syn.cfg.sample
    sampler = args.sampler or sc.sampler
    steps = syn.diffusion.steps if sampler == "ddpm" else args.steps or sc.steps
    guidance = sc.guidance if args.guidance is None else args.guidance
    eta = sc.eta if args.eta is None else args.eta
    real = None
    if args.images:
        if (syn.cfg.condition.speed or syn.transform.wheel_radius is not None) and args.speed is None:
            raise ConfigError(
                "this model uses the keyframe speed (condition.speed / data.speed_norm): give --speed M/S"
            )
        paths = [Path(p) for p in args.images]
        v = args.speed or 0.0  # the speed at the frame (speed_t0_mps, the condition; speed_mps as before)
        rows = [{"image": str(p), "speed_t0_mps": v, "speed_mps": v} for p in paths]
    else:
        ds = PairedDataset(args.dataset, args.split)
        js = ds.indices[: args.limit] if args.limit else ds.indices
        rows = [ds.rows[j] for j in js]
        paths = [Path(args.dataset) / str(r["image"]) for r in rows]
        real = np.asarray(ds.tactile[np.asarray(js, dtype=np.int64)], dtype=np.float32)
    if not rows:
        raise ConfigError("nothing to sample: no images / no pairs in that split")
    feats = syn.features(paths)
    speed = speed_tensor(rows)
    windows = syn.generate(feats, speed, sampler=sampler, steps=steps, guidance=guidance, eta=eta, seed=args.seed)
    out = Path(args.out)
    write_samples(out, windows, rows, model=f"vtsyn:{syn.cfg.name}", sampler=sampler, steps=steps, guidance=guidance)
    plots = plot_samples(out, windows, rows, real, args.max_plots)
    print(
        f"{out}: {len(windows)} windows {windows.shape[1:]} ({sampler}, {steps} steps, guidance {guidance:g}), "
        f"{len(plots)} plots"
    )
    if real is not None:
        from sovkit.vtsyn.eval.spectra import freq_similarity, per_road_spectral_match

        match = per_road_spectral_match(real, windows, [str(r["road_type"]) for r in rows])
        print(
            f"freq similarity {freq_similarity(real, windows):.3f}; per-road spectral match "
            + ", ".join(f"{k} {v:.3f}" for k, v in match.items())
        )
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "sample",
        help="synthesise tactile windows from camera images with a trained run",
        description="Write samples.npy (float32 [N, 3, L], m/s², on the dataset's distance grid), "
        "samples.parquet (id, road_type, lighting, split, model, sampler, steps) and one PNG per "
        "window (real beside synthetic when --dataset is given) into --out.",
    )
    p.add_argument("run", help="run directory (sov train)")
    p.add_argument("--images", nargs="+", metavar="IMG", help="camera JPEG files")
    p.add_argument("--speed", type=float, help="vehicle speed, m/s, for --images (needed when the model uses speed)")
    p.add_argument("--dataset", help="paired dataset: synthesise for its pairs")
    p.add_argument("--split", default="test", help="dataset split (default test)")
    p.add_argument("--limit", type=int, help="at most this many pairs")
    p.add_argument("--out", "-o", required=True, help="output directory")
    p.add_argument("--sampler", choices=["ddpm", "ddim"], help="default: the run's config (ddim)")
    p.add_argument("--steps", type=int, help="DDIM steps (DDPM always takes all T); default: the config's")
    p.add_argument("--guidance", type=float, help="classifier-free guidance scale (1 = conditional model)")
    p.add_argument("--eta", type=float, help="DDIM eta: 0 deterministic, 1 stochastic (default: the config's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", choices=["cpu", "cuda"], help="default: cuda when available")
    p.add_argument("--max-plots", type=int, default=16, help="PNG files to draw at most (default 16)")
    p.set_defaults(func=run)
