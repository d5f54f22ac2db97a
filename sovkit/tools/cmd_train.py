"""``sov train vae|condition|diffusion|all DATASET --config NAME|FILE --out RUN [--nproc N]``."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

from sovkit.vtsyn.baselines.config import KINDS  # classifier, cgan, cvae, diffwave (no torch)
from sovkit.vtsyn.runtime import require_torch

STAGES = ("vae", "condition", "diffusion", "all")


def run(args: argparse.Namespace) -> int:
    """Train one stage or the whole chain (re-launched through torchrun for --nproc > 1)."""
    if args.stage not in KINDS:  # the baselines validate their own configs
        from sovkit.vtsyn.training.config import load_config

        load_config(args.config)  # a bad config fails here, before torch is imported
    require_torch("sov train", ("torch", "torchvision", "pyarrow", "matplotlib", "PIL"))
    if args.nproc > 1 and "LOCAL_RANK" not in os.environ:
        argv = list(sys.argv[1:])
        i = argv.index("--nproc") if "--nproc" in argv else -1
        if i >= 0:
            del argv[i : i + 2]
        argv = [a for a in argv if not a.startswith("--nproc=")]
        cmd = [
            sys.executable,
            "-m",
            "torch.distributed.run",
            "--standalone",
            f"--nproc-per-node={args.nproc}",
            "-m",
            "sovkit.tools.cli",
            *argv,
        ]
        return subprocess.run(cmd, check=False).returncode
    if args.stage in KINDS:
        from sovkit.vtsyn.baselines.train import train_model

        train_model(args.stage, args.dataset, args.config, args.out, condition_from=args.condition_from,
                    resume=args.resume, quiet=args.quiet)  # fmt: skip
        return 0
    from sovkit.vtsyn.training.api import train

    train(
        args.stage,
        args.dataset,
        args.config,
        args.out,
        resume=args.resume,
        stop_after=args.stop_after,
        quiet=args.quiet,
    )
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "train",
        help="train the vtSyn model (VAE, condition encoder, latent diffusion) on a paired dataset",
        description="Train vtSyn on DATASET into the run directory RUN: 'vae' (tactile VAE), "
        "'condition' (ResNet18 image encoder: a local weights file and/or pretraining on the "
        "dataset's road_type x lighting labels), 'diffusion' (conditional 1D U-Net DDPM in the "
        "frozen VAE's latent), or 'all' in that order. RUN gets config.yaml, run.json, "
        "losses.jsonl, loss_<stage>.png and checkpoints/. 'classifier' (road-type 1D CNN), "
        "'cgan', 'cvae', 'diffwave' (the paper's baselines) train with their own tiny|small|paper|paper-exact configs "
        "(sovkit/vtsyn/baselines/configs) into the same run layout; see docs/vtsyn.md.",
    )
    p.add_argument("stage", choices=[*STAGES, *KINDS])
    p.add_argument("dataset", help="paired dataset directory (sov align)")
    p.add_argument("--config", "-c", default="tiny", help="tiny|small|paper|paper-exact|FILE (default tiny)")
    p.add_argument("--out", "-o", required=True, help="run directory (created; one dataset and config per run)")
    p.add_argument("--resume", action="store_true", help="continue the stage from its checkpoint, exactly")
    p.add_argument("--stop-after", type=int, metavar="STEPS", help="stop (with a checkpoint) after this step")
    p.add_argument(
        "--nproc",
        type=int,
        default=1,
        help="processes on this node: DistributedDataParallel via torchrun "
        "(gloo on CPU, NCCL on GPUs); for several nodes run torchrun yourself (docs/vtsyn.md)",
    )
    p.add_argument(
        "--condition-from",
        metavar="RUN",
        help="baselines: reuse this run's finished condition encoder (same dataset) instead of training one",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
