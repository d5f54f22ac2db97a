"""What each stage minimises: ``forward(batch, noise) -> loss`` of the local batch (DDP-wrappable)."""

from __future__ import annotations

import torch
from torch import nn

from sovkit.vtsyn.models.condition import ConditionEmbedding, ImageEncoder, LabelHead
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.unet1d import UNet1D
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training.config import TrainerConfig
from sovkit.vtsyn.training.distributed import Noise


class Denoiser(nn.Module):
    """Condition embedding (image feature + speed, null for guidance) + U-Net: the model EMA tracks."""

    def __init__(self, cfg: TrainerConfig) -> None:
        super().__init__()
        dim = cfg.condition.dim
        self.cond = ConditionEmbedding(dim, cfg.condition.speed)
        self.unet = UNet1D(cfg.unet, cfg.vae.latent_channels, dim)

    def forward(
        self,
        x: torch.Tensor,
        t: torch.Tensor,
        feature: torch.Tensor,
        speed: torch.Tensor,
        keep: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """x [B, Cz, Lz], t [B], feature [B, dim], speed [B] -> eps [B, Cz, Lz]."""
        return self.unet(x, t, self.cond(feature, speed, keep))  # type: ignore[no-any-return]

    def condition(self, feature: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """The U-Net's condition embedding [B, E] of (feature, speed): constant over the sampling steps."""
        out: torch.Tensor = self.unet.cond_mlp(self.cond(feature, speed))
        return out

    def cached(self, x: torch.Tensor, t: torch.Tensor, cond_emb: torch.Tensor) -> torch.Tensor:
        """eps with the condition embedded once (:meth:`condition`); equals ``forward`` without dropout."""
        out: torch.Tensor = self.unet.forward_embedded(x, t, cond_emb)
        return out

    def guided(
        self, x: torch.Tensor, t: torch.Tensor, feature: torch.Tensor, speed: torch.Tensor, guidance: float
    ) -> torch.Tensor:
        """Classifier-free guidance: eps_u + w (eps_c - eps_u); w = 1 is the plain conditional model."""
        if guidance == 1.0:
            out: torch.Tensor = self(x, t, feature, speed)
            return out
        b = x.shape[0]
        keep = torch.arange(2 * b, device=x.device) < b  # [2B]: conditional half, then unconditional
        eps = self(torch.cat([x, x]), torch.cat([t, t]), torch.cat([feature, feature]), torch.cat([speed, speed]), keep)
        eps_c, eps_u = torch.Tensor.chunk(eps, 2)
        return eps_u + guidance * (eps_c - eps_u)


def build_denoiser(cfg: TrainerConfig) -> Denoiser:
    """The denoiser a config describes."""
    return Denoiser(cfg)


class VaeObjective(nn.Module):
    """Stage 1: reconstruction MSE + kl_weight * KL of the scaled windows."""

    def __init__(self, vae: TactileVAE) -> None:
        super().__init__()
        self.vae = vae

    def forward(self, batch: dict[str, torch.Tensor], noise: Noise) -> torch.Tensor:
        x = batch["tactile"]  # [B, 3, L] in [-1, 1]
        eps = noise.randn(x.shape[0], self.vae.cfg.latent_channels, x.shape[2] // self.vae.factor)
        return self.vae.loss(x, eps)


class LabelObjective(nn.Module):
    """Stage 2 (without ImageNet weights): cross-entropy over road_type x lighting."""

    def __init__(self, head: LabelHead) -> None:
        super().__init__()
        self.head = head

    def forward(self, batch: dict[str, torch.Tensor], noise: Noise) -> torch.Tensor:
        return self.head.loss(batch["image"], batch["label"])


class DiffusionObjective(nn.Module):
    """Stage 3: Eq. 13 on normalised VAE latents; condition dropped for a share of samples (CFG)."""

    def __init__(
        self, denoiser: Denoiser, diffusion: GaussianDiffusion, cond_dropout: float, encoder: ImageEncoder | None = None
    ) -> None:
        super().__init__()
        self.denoiser, self.diffusion, self.encoder = denoiser, diffusion, encoder
        self.cond_dropout = cond_dropout

    def forward(self, batch: dict[str, torch.Tensor], noise: Noise) -> torch.Tensor:
        z0 = batch["latent"]  # [B, Cz, Lz]
        b = z0.shape[0]
        feature = self.encoder(batch["image"]) if self.encoder is not None else batch["feature"]  # [B, dim]
        t = noise.randint(self.diffusion.steps, b)
        eps = noise.randn(*z0.shape)
        keep = noise.rand(b) >= self.cond_dropout

        def model(x: torch.Tensor, tt: torch.Tensor) -> torch.Tensor:
            return self.denoiser(x, tt, feature, batch["speed"], keep)  # type: ignore[no-any-return]

        return self.diffusion.loss(model, z0, t, eps)
