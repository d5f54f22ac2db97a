"""Small shared layers: a BatchNorm that syncs over processes on any device, torch's on CUDA, time embedding."""

from __future__ import annotations

import math

import torch
import torch.distributed as dist
from torch import nn


class SyncBatchNorm1d(nn.BatchNorm1d):
    """BatchNorm1d whose training statistics cover the global batch of all processes.

    torch's own ``nn.SyncBatchNorm`` refuses CPU tensors (gloo); this one all-reduces
    [sum, sum of squares, count] with the autograd-aware ``torch.distributed.nn`` collective,
    so a run on N processes computes the same normalisation as one process with the whole
    batch. Without an initialised process group it is plain BatchNorm1d.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # x: [B, C, L]
        if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            out: torch.Tensor = super().forward(x)
            return out
        from torch.distributed.nn.functional import all_reduce

        n_local = torch.tensor([x.shape[0] * x.shape[2]], dtype=x.dtype, device=x.device)
        stats = torch.cat([x.sum(dim=(0, 2)), (x * x).sum(dim=(0, 2)), n_local])  # [2C+1]
        stats = all_reduce(stats)  # type: ignore[no-untyped-call]
        c = x.shape[1]
        n = stats[-1]
        mean = stats[:c] / n  # [C]
        var = stats[c : 2 * c] / n - mean * mean  # biased, as BatchNorm normalises
        if self.track_running_stats and self.running_mean is not None and self.running_var is not None:
            with torch.no_grad():
                m = self.momentum if self.momentum is not None else 0.1
                self.running_mean.lerp_(mean.detach(), m)
                self.running_var.lerp_((var * n / (n - 1)).detach(), m)
                if self.num_batches_tracked is not None:
                    self.num_batches_tracked.add_(1)
        y: torch.Tensor = (x - mean[None, :, None]) / torch.sqrt(var[None, :, None] + self.eps)
        if self.affine:
            y = y * self.weight[None, :, None] + self.bias[None, :, None]
        return y


def sync_batchnorms(module: nn.Module, device: torch.device, world: int) -> nn.Module:
    """Under DDP on CUDA, every BatchNorm of ``module`` (the ResNet's BatchNorm2d, the 1D nets') as torch's
    ``nn.SyncBatchNorm`` (NCCL); same parameter and buffer names, so checkpoints load either way.

    Elsewhere ``module`` is returned as it is: torch's refuses CPU tensors, and on gloo the 1D nets'
    :class:`SyncBatchNorm1d` all-reduces the statistics itself.
    """
    if world > 1 and device.type == "cuda":
        out: nn.Module = nn.SyncBatchNorm.convert_sync_batchnorm(module)  # type: ignore[no-untyped-call]
        return out
    return module


def sinusoidal_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """[B] (float or int) -> [B, dim] sin/cos features (Transformer / DDPM time embedding)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None, :]  # [B, half]
    emb = torch.cat([torch.sin(args), torch.cos(args)], dim=1)
    return emb if dim % 2 == 0 else torch.nn.functional.pad(emb, (0, 1))
