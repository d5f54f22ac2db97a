"""``sov train vae|condition|diffusion|all DATASET --config NAME|FILE --out RUN [--nproc N] [--nnodes M ...]``."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

from sovkit.errors import ConfigError
from sovkit.vtsyn.baselines.config import KINDS  # classifier, cgan, cvae, diffwave (no torch)
from sovkit.vtsyn.runtime import require_torch

STAGES = ("vae", "condition", "diffusion", "all")


def run(args: argparse.Namespace) -> int:
    """Train one stage or the whole chain (re-launched through torchrun for --nproc > 1)."""
    if args.stage not in KINDS:  # the baselines validate their own configs
        from sovkit.vtsyn.training.config import load_config

        load_config(args.config)  # a bad config fails here, before torch is imported
    require_torch("sov train", ("torch", "torchvision", "pyarrow", "matplotlib", "PIL"))
    if (args.nproc > 1 or args.nnodes > 1) and "LOCAL_RANK" not in os.environ:
        return subprocess.run(torchrun_command(args, sys.argv[1:]), check=False).returncode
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


LAUNCH_OPTIONS = ("--nproc", "--nnodes", "--node-rank", "--rdzv-endpoint", "--rdzv-id")


def torchrun_command(args: argparse.Namespace, argv: list[str]) -> list[str]:
    """The torchrun (``torch.distributed.run``) line that re-runs ``sov train`` in every process:
    ``--standalone`` on one node, c10d rendezvous at ``--rdzv-endpoint`` across ``--nnodes``."""
    if args.nnodes < 1 or args.nproc < 1:
        raise ConfigError(f"--nnodes {args.nnodes} --nproc {args.nproc}: need at least one of each")
    rest, skip = [], False
    for a in argv:  # the launcher's own options are not passed on to the processes
        if skip:
            skip = False
        elif a in LAUNCH_OPTIONS:
            skip = True
        elif not a.startswith(tuple(f"{o}=" for o in LAUNCH_OPTIONS)):
            rest.append(a)
    launch = [sys.executable, "-m", "torch.distributed.run", f"--nproc-per-node={args.nproc}"]
    if args.nnodes == 1:
        launch.append("--standalone")
    else:
        if not args.rdzv_endpoint:
            raise ConfigError(f"--nnodes {args.nnodes}: give --rdzv-endpoint HOST:PORT (a host every node reaches)")
        if not 0 <= args.node_rank < args.nnodes:
            raise ConfigError(f"--node-rank {args.node_rank}: need 0..{args.nnodes - 1}")
        launch += [f"--nnodes={args.nnodes}", f"--node-rank={args.node_rank}", "--rdzv-backend=c10d",
                   f"--rdzv-endpoint={args.rdzv_endpoint}", f"--rdzv-id={args.rdzv_id}"]  # fmt: skip
    return [*launch, "-m", "sovkit.tools.cli", *rest]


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
    p.add_argument(
        "dataset",
        help="paired dataset directory (sov align), or its webdataset export (sov dataset export): a directory "
        "with shards.json or s3://bucket/prefix, streamed",
    )
    p.add_argument("--config", "-c", default="tiny", help="tiny|small|paper|paper-exact|FILE (default tiny)")
    p.add_argument("--out", "-o", required=True, help="run directory (created; one dataset and config per run)")
    p.add_argument("--resume", action="store_true", help="continue the stage from its checkpoint, exactly")
    p.add_argument("--stop-after", type=int, metavar="STEPS", help="stop (with a checkpoint) after this step")
    p.add_argument(
        "--nproc",
        type=int,
        default=1,
        help="processes on this node: DistributedDataParallel via torchrun (gloo on CPU, NCCL on GPUs)",
    )
    p.add_argument("--nnodes", type=int, default=1, help="nodes of the run: the same command on each (docs/vtsyn.md)")
    p.add_argument("--node-rank", type=int, default=0, metavar="K", help="this node's rank, 0..N-1 (with --nnodes)")
    p.add_argument("--rdzv-endpoint", metavar="HOST:PORT",
                   help="with --nnodes: torchrun's c10d rendezvous, served on HOST (e.g. node 0)")  # fmt: skip
    p.add_argument("--rdzv-id", default="sov-train", help="with --nnodes: the job's id, equal on every node")
    p.add_argument(
        "--condition-from",
        metavar="RUN",
        help="baselines: reuse this run's finished condition encoder (same dataset) instead of training one",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
