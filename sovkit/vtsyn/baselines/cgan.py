"""Conditional GAN baseline: noise + image/speed condition -> window; projection discriminator, hinge loss.

Both networks train in one optimizer step (simultaneous gradient descent), so the shared
training loop (checkpoints, resume, NaN check) applies unchanged: the discriminator's loss
sees the generator's output detached, and the generator's loss runs the discriminator with
its parameters detached (``torch.func.functional_call``).
"""

from __future__ import annotations

import torch
from torch import nn
from torch.func import functional_call

from sovkit.vtsyn.baselines.config import CganConfig
from sovkit.vtsyn.baselines.nets import ConvDecoder, ConvEncoder
from sovkit.vtsyn.models.condition import ConditionEmbedding
from sovkit.vtsyn.training.distributed import Noise


class Generator(nn.Module):
    """(z [B, noise_dim], feature [B, dim], speed [B]) -> window [B, 3, L] in (-1, 1)."""

    def __init__(self, cfg: CganConfig, dim: int, speed: bool, length: int) -> None:
        super().__init__()
        self.noise_dim = cfg.noise_dim
        self.cond = ConditionEmbedding(dim, speed)
        self.decoder = ConvDecoder(cfg.noise_dim + dim, cfg.channels, length)

    def forward(self, z: torch.Tensor, feature: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.decoder(torch.cat([z, self.cond(feature, speed)], dim=1))
        return out


class Discriminator(nn.Module):
    """(window, feature, speed) -> score [B]: linear(h) + <embed(c), h> (projection discriminator)."""

    def __init__(self, cfg: CganConfig, dim: int, speed: bool) -> None:
        super().__init__()
        self.cond = ConditionEmbedding(dim, speed)
        self.encoder = ConvEncoder(cfg.disc_channels, kernel=5, norm="none", slope=0.2)
        self.out = nn.Linear(self.encoder.out_dim, 1)
        self.embed = nn.Linear(dim, self.encoder.out_dim)

    def forward(self, x: torch.Tensor, feature: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        h = self.encoder(x)  # [B, C]
        c = self.embed(self.cond(feature, speed))  # [B, C]
        return self.out(h).squeeze(1) + (h * c).sum(dim=1)  # type: ignore[no-any-return]


class CganObjective(nn.Module):
    """Hinge loss of D plus the generator's -D(G(z, c)) with D held fixed."""

    def __init__(self, gen: Generator, disc: Discriminator) -> None:
        super().__init__()
        self.gen, self.disc = gen, disc

    def forward(self, batch: dict[str, torch.Tensor], noise: Noise) -> torch.Tensor:
        x, f, v = batch["tactile"], batch["feature"], batch["speed"]  # [B, 3, L], [B, dim], [B]
        fake = self.gen(noise.randn(x.shape[0], self.gen.noise_dim), f, v)
        loss_d = torch.relu(1 - self.disc(x, f, v)).mean() + torch.relu(1 + self.disc(fake.detach(), f, v)).mean()
        fixed = {k: p.detach() for k, p in self.disc.named_parameters()}
        loss_g = -functional_call(self.disc, fixed, (fake, f, v)).mean()
        return loss_d + loss_g  # type: ignore[no-any-return]


@torch.no_grad()
def generate(gen: Generator, feature: torch.Tensor, speed: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Windows in (-1, 1) for features [N, dim] and speeds [N]; ``generator`` on the features' device."""
    z = torch.randn(len(feature), gen.noise_dim, generator=generator, device=feature.device)
    return gen(z, feature, speed)  # type: ignore[no-any-return]
