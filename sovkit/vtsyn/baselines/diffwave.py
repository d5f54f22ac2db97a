"""DiffWave baseline (Kong et al. 2021) in signal space, conditioned on the image embedding (+ speed).

Non-causal dilated residual stack as in lmnt-com/diffwave ``model.py``: input 1x1 conv,
``layers`` residual layers (dilated conv 3, dilation 2^(i mod cycle), gated tanh x sigmoid,
1x1 conv to residual + skip), skip sum, two 1x1 convs. DiffWave's local mel conditioner is
replaced by the global condition vector, projected per layer and added before the gate.
Training and ancestral sampling use vtSyn's ``GaussianDiffusion`` with DiffWave's schedule.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from sovkit.vtsyn.baselines.config import DiffwaveConfig
from sovkit.vtsyn.models.condition import ConditionEmbedding
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.layers import sinusoidal_embedding
from sovkit.vtsyn.training.distributed import Noise

STEP_DIM = 128


class ResidualLayer(nn.Module):
    def __init__(self, channels: int, dilation: int, cond_dim: int) -> None:
        super().__init__()
        self.dilated = nn.Conv1d(channels, 2 * channels, 3, padding=dilation, dilation=dilation)
        self.step = nn.Linear(4 * STEP_DIM, channels)
        self.cond = nn.Linear(cond_dim, 2 * channels)
        self.out = nn.Conv1d(channels, 2 * channels, 1)

    def forward(self, x: torch.Tensor, step: torch.Tensor, cond: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        y = self.dilated(x + self.step(step)[:, :, None]) + self.cond(cond)[:, :, None]  # [B, 2C, L]
        gate, filt = y.chunk(2, dim=1)
        residual, skip = self.out(torch.sigmoid(gate) * torch.tanh(filt)).chunk(2, dim=1)
        return (x + residual) / math.sqrt(2.0), skip


class DiffWave(nn.Module):
    """eps_theta(x_t [B, 3, L], t [B], feature [B, dim], speed [B]) -> [B, 3, L]."""

    def __init__(self, cfg: DiffwaveConfig, dim: int, speed: bool) -> None:
        super().__init__()
        c = cfg.residual_channels
        self.input = nn.Sequential(nn.Conv1d(3, c, 1), nn.ReLU())
        self.step_mlp = nn.Sequential(
            nn.Linear(STEP_DIM, 4 * STEP_DIM), nn.SiLU(), nn.Linear(4 * STEP_DIM, 4 * STEP_DIM)
        )
        self.cond = ConditionEmbedding(dim, speed)
        self.layers = nn.ModuleList(ResidualLayer(c, 2 ** (i % cfg.dilation_cycle), dim) for i in range(cfg.layers))
        self.skip = nn.Sequential(nn.Conv1d(c, c, 1), nn.ReLU())
        self.output = nn.Conv1d(c, 3, 1)
        nn.init.zeros_(self.output.weight)
        if self.output.bias is not None:
            nn.init.zeros_(self.output.bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, feature: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        h = self.input(x)  # [B, C, L]
        step = self.step_mlp(sinusoidal_embedding(t, STEP_DIM))  # [B, 4*STEP_DIM]
        c = self.cond(feature, speed)  # [B, dim]
        skip = torch.zeros_like(h)
        for layer in self.layers:
            h, s = layer(h, step, c)
            skip = skip + s
        out: torch.Tensor = self.output(self.skip(skip / math.sqrt(len(self.layers))))
        return out


def schedule(cfg: DiffwaveConfig) -> GaussianDiffusion:
    """DiffWave's linear betas; ancestral steps with the posterior variance (as DiffWave samples)."""
    return GaussianDiffusion(cfg.steps, cfg.beta_start, cfg.beta_end, "posterior")


class DiffwaveObjective(nn.Module):
    def __init__(self, model: DiffWave, diffusion: GaussianDiffusion) -> None:
        super().__init__()
        self.model, self.diffusion = model, diffusion

    def forward(self, batch: dict[str, torch.Tensor], noise: Noise) -> torch.Tensor:
        x0, f, v = batch["tactile"], batch["feature"], batch["speed"]
        t = noise.randint(self.diffusion.steps, x0.shape[0])

        def eps(x: torch.Tensor, tt: torch.Tensor) -> torch.Tensor:
            return self.model(x, tt, f, v)  # type: ignore[no-any-return]

        return self.diffusion.loss(eps, x0, t, noise.randn(*x0.shape))


@torch.no_grad()
def generate(model: DiffWave, diffusion: GaussianDiffusion, feature: torch.Tensor, speed: torch.Tensor, *,
             length: int, generator: torch.Generator) -> torch.Tensor:  # fmt: skip
    """Ancestral sampling over all T steps -> windows (scaled units) [N, 3, length]."""

    def eps(x: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        return model(x, t, feature, speed)  # type: ignore[no-any-return]

    return diffusion.sample(
        eps, (len(feature), 3, length), "ddpm", diffusion.steps, eta=0.0, generator=generator, device=feature.device
    )
