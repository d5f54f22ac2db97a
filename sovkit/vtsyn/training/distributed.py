"""Device, precision and processes: one process, or DistributedDataParallel under torchrun.

``sov train ... --nproc N`` re-runs itself through ``torch.distributed.run`` (torchrun); each
process then finds RANK / WORLD_SIZE / LOCAL_RANK in its environment and joins a process
group (NCCL on GPUs, gloo on CPU). The batch size in the config is the global one.

Every process draws the random numbers of the *global* batch from the same seeded generator
and keeps its own rows (``[rank::world]``, matching DistributedSampler's interleaving), so a
run on N processes sees the same noise per sample as one process with the whole batch.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

from sovkit.errors import ConfigError
from sovkit.vtsyn.models.layers import sync_batchnorms
from sovkit.vtsyn.training.config import TrainerConfig


@dataclass
class Noise:
    """Random draws for the local batch, cut out of the global batch's draws."""

    gen: torch.Generator
    rank: int
    world: int
    device: torch.device

    def _cut(self, x: torch.Tensor) -> torch.Tensor:
        return x[self.rank :: self.world].to(self.device)

    def randn(self, *local_shape: int) -> torch.Tensor:
        shape = (local_shape[0] * self.world, *local_shape[1:])
        return self._cut(torch.randn(shape, generator=self.gen, device=self.gen.device))

    def randint(self, high: int, n: int) -> torch.Tensor:
        return self._cut(torch.randint(0, high, (n * self.world,), generator=self.gen, device=self.gen.device))

    def rand(self, n: int) -> torch.Tensor:
        return self._cut(torch.rand(n * self.world, generator=self.gen, device=self.gen.device))


@dataclass
class Context:
    """Where and how a process trains."""

    device: torch.device
    amp_dtype: torch.dtype | None
    seed: int
    rank: int = 0
    world: int = 1
    local_rank: int = 0
    compile: bool = False
    quiet: bool = False
    compile_backend: str = "inductor"

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def noise(self, gen: torch.Generator) -> Noise:
        return Noise(gen, self.rank, self.world, self.device)

    def wrap(self, module: nn.Module) -> nn.Module:
        """DDP around the objective when there are several processes (torch's SyncBatchNorm on CUDA);
        torch.compile when asked."""
        out = module
        if self.world > 1:
            from torch.nn.parallel import DistributedDataParallel

            ids = [self.device.index] if self.device.type == "cuda" else None
            out = DistributedDataParallel(
                sync_batchnorms(module, self.device, self.world), device_ids=ids, broadcast_buffers=False
            )
        if self.compile:
            out = torch.compile(out, backend=self.compile_backend)  # type: ignore[assignment]
        return out

    def means(self, x: torch.Tensor) -> list[float]:
        """Means over the processes of a vector of per-step losses: one all-reduce, one host sync."""
        if self.world > 1:
            x = x.clone()
            dist.all_reduce(x)
            x /= self.world
        return [float(v) for v in x.cpu().tolist()]

    def barrier(self) -> None:
        if self.world > 1:
            dist.barrier()

    def checksums(self, modules: dict[str, nn.Module]) -> list[float]:
        """Sum of every parameter per process (equal on all ranks when DDP kept them in sync)."""
        with torch.no_grad():
            total = sum(float(p.double().sum()) for m in modules.values() for p in m.parameters())
        if self.world == 1:
            return [total]
        out: list[Any] = [None] * self.world
        dist.all_gather_object(out, total)
        return [float(v) for v in out]

    def say(self, msg: str) -> None:
        if self.is_main and not self.quiet:
            print(msg, flush=True)


def make_context(cfg: TrainerConfig, quiet: bool = False) -> Context:
    """Pick the device and precision, join the process group under torchrun."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank, local_rank = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    cuda = cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available())
    if cuda:
        torch.cuda.set_device(local_rank)
        device = torch.device("cuda", local_rank)
    else:
        device = torch.device("cpu")
    if cfg.threads > 0:
        torch.set_num_threads(max(1, cfg.threads // world) if world > 1 else cfg.threads)
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo")
    if cfg.compile:
        backends = torch.compiler.list_backends(exclude_tags=())
        if cfg.compile_backend not in backends:
            raise ConfigError(f"compile_backend {cfg.compile_backend!r}: torch knows {', '.join(backends)}")
    return Context(device, autocast_dtype(cfg.precision, cuda), cfg.seed, rank, world, local_rank, cfg.compile,
                   quiet, cfg.compile_backend)  # fmt: skip


def autocast_dtype(precision: str, cuda: bool) -> torch.dtype | None:
    """The autocast dtype of ``precision``: auto is bf16 (fp16 where bf16 is missing) on CUDA and fp32 on
    the CPU; bf16 and fp16 autocast where asked, on either device (fp16 with a GradScaler)."""
    if precision == "auto":
        if not cuda:
            return None
        return torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
    return {"fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}[precision]


def shutdown() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
