"""The training loop shared by every stage: AdamW, warm-up, clipping, EMA, autocast, checkpoints, resume.

An *objective* is an ``nn.Module`` whose ``forward(batch, ctx)`` returns the loss of the
local batch; it is wrapped in DistributedDataParallel when the run has several processes.
"""

from __future__ import annotations

import contextlib
import copy
import math
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from sovkit.vtsyn.errors import TrainingError
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.config import OptimConfig
from sovkit.vtsyn.training.distributed import Context
from sovkit.vtsyn.training.rundir import Run

Batches = Callable[[int, int], Iterable[dict[str, torch.Tensor]]]  # (epoch, skip batches) -> batches


class EMA(nn.Module):
    """Exponential moving average of a module's parameters (buffers copied).

    The decay warms up as min(decay, (1 + n) / (10 + n)) after n updates, so short runs are
    not dominated by the initial weights.
    """

    def __init__(self, model: nn.Module, decay: float) -> None:
        super().__init__()
        self.decay = decay
        self.shadow = copy.deepcopy(model).requires_grad_(False).eval()
        self.updates: torch.Tensor
        self.register_buffer("updates", torch.zeros((), dtype=torch.long))

    @torch.no_grad()
    def update(self, model: nn.Module) -> None:
        n = self.updates.double()  # on the module's device: no host sync (``int(updates)`` would wait for it)
        decay = torch.clamp((1 + n) / (10 + n), max=self.decay)
        self.updates += 1
        for e, p in zip(self.shadow.parameters(), model.parameters(), strict=True):
            e.lerp_(p.detach(), (1.0 - decay).to(e.dtype))
        for eb, b in zip(self.shadow.buffers(), model.buffers(), strict=True):
            eb.copy_(b)


@dataclass
class FitResult:
    """What a stage did (also written to run.json)."""

    steps: int
    first_loss: float | None
    last_loss: float | None
    seconds: float
    samples_per_s: float
    finished: bool
    extra: dict[str, Any] = field(default_factory=dict)


def fit(
    stage: str,
    objective: nn.Module,
    ctx: Context,
    opt: OptimConfig,
    *,
    batches: Batches,
    steps_per_epoch: int,
    run: Run,
    save: dict[str, nn.Module],
    extra: dict[str, Any],
    config_text: str,
    ema: EMA | None = None,
    ema_of: nn.Module | None = None,
    resume: bool = False,
    stop_after: int | None = None,
    quiet: bool = False,
) -> FitResult:
    """Train ``objective`` for ``opt.epochs`` epochs; ``save`` names the modules the checkpoint keeps."""
    from tqdm import tqdm

    if steps_per_epoch < 1 and opt.epochs > 0:
        raise TrainingError(f"{stage}: fewer training pairs than one batch of {opt.batch_size}")
    total = opt.epochs * steps_per_epoch
    params = [p for p in objective.parameters() if p.requires_grad]
    optimizer = torch.optim.AdamW(params, lr=opt.lr, weight_decay=opt.weight_decay)
    scaler = torch.amp.GradScaler(ctx.device.type, enabled=ctx.amp_dtype == torch.float16)
    gen = torch.Generator("cpu").manual_seed(ctx.seed + 7919 * (1 + len(stage)))  # on the CPU: same draws anywhere
    step, path = 0, ckpt.checkpoint_path(run.root, stage)
    if resume and path.exists():
        state = ckpt.load(path, ctx.device)
        for name, module in save.items():
            module.load_state_dict(state["model"][name])
        optimizer.load_state_dict(state["optimizer"])
        scaler.load_state_dict(state["scaler"])
        if ema is not None and state.get("ema") is not None:
            ema.load_state_dict(state["ema"])
        ckpt.set_rng_state(state["rng"], gen)
        step = int(state["step"])
        run.truncate_log(stage, step)
        ctx.say(f"{stage}: resuming at step {step}/{total}")
    model: nn.Module = ctx.wrap(objective)

    def write(done: bool) -> None:
        if ctx.is_main:
            ckpt.save(
                path,
                {
                    "stage": stage,
                    "step": step,
                    "done": done,
                    "total_steps": total,
                    "config": config_text,
                    "model": {n: m.state_dict() for n, m in save.items()},
                    "optimizer": optimizer.state_dict(),
                    "scaler": scaler.state_dict(),
                    "ema": None if ema is None else ema.state_dict(),
                    "rng": ckpt.rng_state(gen),
                    "extra": extra,
                },
            )
        ctx.barrier()

    bar = tqdm(total=total, initial=step, desc=stage, unit="step", disable=quiet or not ctx.is_main, file=sys.stderr)
    first = last = None
    t0, seen, stopped = time.perf_counter(), 0, False
    pending: list[tuple[int, int, float, torch.Tensor]] = []  # (step, epoch, lr, loss on the device) since a sync

    def sync() -> None:
        """One host sync for the steps since the last: all-reduced losses, NaN check, log lines, progress bar."""
        nonlocal first, last
        if not pending:
            return
        values = ctx.means(torch.stack([loss for *_, loss in pending]))
        rate = seen / max(time.perf_counter() - t0, 1e-9)
        for (at, ep, lr_at, _), value in zip(pending, values, strict=True):
            if not math.isfinite(value):
                raise TrainingError(f"{stage}: loss is {value} at step {at} (epoch {ep}); stopped")
            first = value if first is None else first
            if at % opt.log_every == 0 or at == total:
                run.log({"stage": stage, "step": at, "epoch": ep, "loss": value, "lr": lr_at, "samples_per_s": rate})
        last = values[-1]
        bar.set_postfix(loss=f"{last:.4g}", samples_s=f"{rate:.0f}")
        bar.update(len(pending))
        pending.clear()

    model.train()
    while step < total and not stopped:
        epoch = step // steps_per_epoch
        for cpu_batch in batches(epoch, step % steps_per_epoch):
            lr = opt.lr * min(1.0, (step + 1) / opt.warmup_steps) if opt.warmup_steps else opt.lr
            for group in optimizer.param_groups:
                group["lr"] = lr
            batch = {k: v.to(ctx.device, non_blocking=True) for k, v in cpu_batch.items()}
            with torch.autocast(
                ctx.device.type, dtype=ctx.amp_dtype or torch.float32, enabled=ctx.amp_dtype is not None
            ):
                loss = model(batch, ctx.noise(gen))
            optimizer.zero_grad(set_to_none=True)
            scaler.scale(loss).backward()
            if opt.grad_clip > 0:
                scaler.unscale_(optimizer)
                torch.nn.utils.clip_grad_norm_(params, opt.grad_clip)
            scaler.step(optimizer)
            scaler.update()
            if ema is not None and ema_of is not None:
                ema.update(ema_of)
            step += 1
            seen += opt.batch_size
            pending.append((step, epoch, lr, loss.detach().float()))
            end = step >= total or (stop_after is not None and step >= stop_after)
            if first is None or step % opt.log_every == 0 or end or step % opt.checkpoint_every == 0:
                sync()
            if step % opt.checkpoint_every == 0 and step < total:
                write(done=False)
            if end:
                stopped = stop_after is not None and step < total
                break
    sync()
    bar.close()
    elapsed = time.perf_counter() - t0
    write(done=step >= total)
    result = FitResult(step, first, last, elapsed, seen / max(elapsed, 1e-9), step >= total)
    result.extra["param_checksums"] = ctx.checksums(save)
    if ctx.is_main:
        run.plot(stage)
        run.update(
            stages={
                stage: {
                    "steps": step,
                    "total_steps": total,
                    "finished": result.finished,
                    "first_loss": first,
                    "last_loss": last,
                    "seconds": round(elapsed, 2),
                    "samples_per_s": round(result.samples_per_s, 1),
                    "world_size": ctx.world,
                    "param_checksums": result.extra["param_checksums"],
                }
            }
        )
    with contextlib.suppress(Exception):
        model.eval()
    return result
