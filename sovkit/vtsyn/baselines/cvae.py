"""Conditional VAE baseline: q(z | x, c) by a conv encoder, p(x | z, c) by an upsampling decoder.

At sampling time z ~ N(0, I): the decoder's output for a given image tends to the mean
window of that condition, which keeps its RMSE low and its spectra and classifier scores poor
(the paper's Tables II-III show the same).
"""

from __future__ import annotations

import torch
from torch import nn

from sovkit.vtsyn.baselines.config import CvaeConfig
from sovkit.vtsyn.baselines.nets import ConvDecoder, ConvEncoder
from sovkit.vtsyn.models.condition import ConditionEmbedding
from sovkit.vtsyn.training.distributed import Noise


class Cvae(nn.Module):
    """Encoder [B, 3, L] + condition -> (mu, logvar) [B, Z]; decoder z + condition -> [B, 3, L] in (-1, 1)."""

    def __init__(self, cfg: CvaeConfig, dim: int, speed: bool, length: int) -> None:
        super().__init__()
        self.latent_dim, self.kl_weight = cfg.latent_dim, cfg.kl_weight
        self.cond = ConditionEmbedding(dim, speed)
        self.encoder = ConvEncoder(list(reversed(cfg.channels)), kernel=5, norm="batch")
        self.head = nn.Linear(self.encoder.out_dim + dim, 2 * cfg.latent_dim)
        self.decoder = ConvDecoder(cfg.latent_dim + dim, cfg.channels, length)

    def decode(self, z: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.decoder(torch.cat([z, c], dim=1))
        return out

    def loss(self, x: torch.Tensor, feature: torch.Tensor, speed: torch.Tensor, eps: torch.Tensor) -> torch.Tensor:
        """Reconstruction MSE + kl_weight * KL(q || N(0, I)) (summed over z, averaged over the batch)."""
        c = self.cond(feature, speed)  # [B, dim]
        mu, logvar = self.head(torch.cat([self.encoder(x), c], dim=1)).chunk(2, dim=1)  # [B, Z] each
        logvar = logvar.clamp(-20, 10)
        recon = self.decode(mu + torch.exp(0.5 * logvar) * eps, c)
        kl = 0.5 * (mu**2 + logvar.exp() - 1 - logvar).sum(dim=1).mean()
        loss: torch.Tensor = torch.mean((recon.float() - x.float()) ** 2) + self.kl_weight * kl
        return loss


class CvaeObjective(nn.Module):
    def __init__(self, model: Cvae) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict[str, torch.Tensor], noise: Noise) -> torch.Tensor:
        x = batch["tactile"]
        return self.model.loss(x, batch["feature"], batch["speed"], noise.randn(x.shape[0], self.model.latent_dim))


@torch.no_grad()
def generate(model: Cvae, feature: torch.Tensor, speed: torch.Tensor, generator: torch.Generator) -> torch.Tensor:
    """Windows in (-1, 1): decode z ~ N(0, I) with the condition; ``generator`` on the features' device."""
    z = torch.randn(len(feature), model.latent_dim, generator=generator, device=feature.device)
    return model.decode(z, model.cond(feature, speed))
