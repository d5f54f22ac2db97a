"""1D VAE for tactile windows [3, L] (the paper's III-D-1): ConvLayers, SelfAttention1D, tanh out."""

from __future__ import annotations

import torch
from torch import nn

from sovkit.vtsyn.models.layers import SyncBatchNorm1d
from sovkit.vtsyn.training.config import VaeConfig

IN_CHANNELS = 3  # radial, tangential, lateral


class ConvLayer(nn.Module):
    """Conv1d (or ConvTranspose1d) + BatchNorm + ReLU, plus a 1D residual (projected when the shape changes)."""

    def __init__(self, c_in: int, c_out: int, stride: int, transpose: bool = False) -> None:
        super().__init__()
        k, p = (4, 1) if stride == 2 else (3, 1)  # stride 2: L -> L/2 (or 2L); stride 1: same length
        conv = nn.ConvTranspose1d if transpose else nn.Conv1d
        self.body = nn.Sequential(conv(c_in, c_out, k, stride, p, bias=False), SyncBatchNorm1d(c_out), nn.ReLU())
        self.skip: nn.Module = (
            nn.Identity() if c_in == c_out and stride == 1 else conv(c_in, c_out, stride, stride)  # 1x1 / 2x2 proj
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, c_in, L] -> [B, c_out, L / stride or L * stride]
        out: torch.Tensor = self.body(x) + self.skip(x)
        return out


class SelfAttention1D(nn.Module):
    """Paper Eq. 4-8: transpose, LayerNorm, MHA + residual, FFN + residual, transpose back."""

    def __init__(self, channels: int, heads: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(channels)
        self.mha = nn.MultiheadAttention(channels, heads, batch_first=True)
        self.ffn = nn.Sequential(
            nn.LayerNorm(channels), nn.Linear(channels, 4 * channels), nn.GELU(), nn.Linear(4 * channels, channels)
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, C, L] -> [B, C, L]
        xt = x.transpose(1, 2)  # [B, L, C]: Eq. 4
        ln = self.norm(xt)  # Eq. 5
        attn = self.mha(ln, ln, ln, need_weights=False)[0] + xt  # Eq. 6
        out = self.ffn(attn) + attn  # Eq. 7
        y: torch.Tensor = out.transpose(1, 2)  # Eq. 8
        return y


class Encoder(nn.Module):
    """[B, 3, L] -> mean and log-variance [B, latent_channels, L / downsampling]."""

    def __init__(self, cfg: VaeConfig) -> None:
        super().__init__()
        c, s = cfg.channels, cfg.strides
        self.layers = nn.ModuleList([ConvLayer(IN_CHANNELS if i == 0 else c[i - 1], c[i], s[i]) for i in range(4)])
        self.attention = SelfAttention1D(c[1], cfg.heads)
        k = 4 if cfg.latent_stride == 2 else 3
        self.out = nn.Conv1d(c[3], 2 * cfg.latent_channels, k, cfg.latent_stride, 1)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i == 1:
                x = self.attention(x)  # after the second ConvLayer
        mean, logvar = self.out(x).chunk(2, dim=1)  # [B, Cz, Lz] each
        return mean, logvar.clamp(-30.0, 20.0)


class Decoder(nn.Module):
    """Mirror of the encoder with ConvTranspose1d: [B, Cz, Lz] -> [B, 3, L] in [-1, 1] (tanh)."""

    def __init__(self, cfg: VaeConfig) -> None:
        super().__init__()
        c, s = cfg.channels[::-1], cfg.strides[::-1]
        k = 4 if cfg.latent_stride == 2 else 3
        self.inp = nn.ConvTranspose1d(cfg.latent_channels, c[0], k, cfg.latent_stride, 1)
        self.layers = nn.ModuleList(
            [ConvLayer(c[i], c[i + 1] if i < 3 else c[3], s[i], transpose=True) for i in range(4)]
        )
        self.attention = SelfAttention1D(c[2], cfg.heads)  # mirrors the encoder's (after its 2nd layer)
        self.out = nn.Conv1d(c[3], IN_CHANNELS, 3, 1, 1)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        x = self.inp(z)
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i == 1:
                x = self.attention(x)
        return torch.tanh(self.out(x))


class TactileVAE(nn.Module):
    """Encoder + reparameterisation + decoder; ``loss`` is reconstruction MSE + kl_weight * KL."""

    def __init__(self, cfg: VaeConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)

    @property
    def factor(self) -> int:
        """Window length / latent length."""
        f = self.cfg.latent_stride
        for s in self.cfg.strides:
            f *= s
        return f

    def forward(self, x: torch.Tensor, noise: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """x [B, 3, L] scaled to [-1, 1], noise [B, Cz, Lz] ~ N(0, I) -> (recon, mean, logvar)."""
        mean, logvar = self.encoder(x)
        z = mean + torch.exp(0.5 * logvar) * noise  # reparameterisation
        return self.decoder(z), mean, logvar

    def loss(self, x: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        recon, mean, logvar = self(x, noise)
        mse = torch.mean((recon.float() - x.float()) ** 2)
        kl = -0.5 * torch.mean(1 + logvar.float() - mean.float() ** 2 - logvar.float().exp())
        return mse + self.cfg.kl_weight * kl
