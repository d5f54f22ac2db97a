"""Entry points used by ``sov train`` and ``sov sample`` (and by tests, in-process)."""

from __future__ import annotations

import platform
from pathlib import Path
from typing import Any

import torch

from sovkit.alignment.dataset import DatasetError
from sovkit.extras import require
from sovkit.vtsyn.training.config import config_yaml, load_config
from sovkit.vtsyn.training.distributed import make_context, shutdown
from sovkit.vtsyn.training.rundir import Run
from sovkit.vtsyn.training.stages import STAGES, Job
from sovkit.vtsyn.training.stream import is_shard_url


def train(
    stage: str,
    dataset: str | Path,
    config: str,
    out: str | Path,
    *,
    resume: bool = False,
    stop_after: int | None = None,
    quiet: bool = False,
) -> dict[str, Any]:
    """Run one stage (vae, condition, diffusion) or ``all``; returns {stage: FitResult as dict}.

    ``dataset`` is a dataset directory or a webdataset export (a directory with shards.json, or s3://...)."""
    cfg, _ = load_config(config)
    text = config_yaml(cfg)
    shards = is_shard_url(str(dataset))
    root: str | Path = str(dataset) if shards else Path(dataset)
    if not shards and not (Path(root) / "manifest.json").exists():
        raise DatasetError(f"{root}: no manifest.json, not a dataset")
    if shards:
        require("sov train from shards", "export", ("webdataset", "fsspec"))
    ctx = make_context(cfg, quiet)
    try:
        torch.manual_seed(cfg.seed)
        run = Run(out, writer=ctx.is_main)
        dev = f"{ctx.device} x{ctx.world}" + (f" autocast {ctx.amp_dtype}" if ctx.amp_dtype else " fp32")
        job = Job(cfg, text, root, run, ctx, resume=resume, stop_after=stop_after, quiet=quiet)
        run.start(text, root, f"{dev} ({platform.processor() or platform.machine()}, torch {torch.__version__})",
                  manifest_sha=job.manifest_sha)  # fmt: skip
        ctx.barrier()
        results: dict[str, Any] = {}
        for name in STAGES if stage == "all" else (stage,):
            torch.manual_seed(cfg.seed)
            r = getattr(job, name)()
            results[name] = r.__dict__
            ctx.say(
                f"{name}: {r.steps} steps, loss {_fmt(r.first_loss)} -> {_fmt(r.last_loss)}, "
                f"{r.samples_per_s:.0f} samples/s" + ("" if r.finished else " (stopped; continue with --resume)")
            )
            if not r.finished:
                break
        return results
    finally:
        shutdown()


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.4g}"
