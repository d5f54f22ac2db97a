"""Conditional 1D U-Net that predicts the noise in a VAE latent [B, Cz, Lz].

Time (sinusoidal embedding + MLP) and the condition (256-d image feature, + speed) are
summed into one embedding that every residual block adds to its features (scale and shift
after the first GroupNorm, as in DDPM/ADM).
"""

from __future__ import annotations

import torch
from torch import nn

from sovkit.vtsyn.models.layers import sinusoidal_embedding
from sovkit.vtsyn.training.config import UNetConfig


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(8, c)


class ResBlock(nn.Module):
    """GroupNorm, SiLU, Conv1d, (+ embedding as scale/shift), GroupNorm, SiLU, Dropout, Conv1d, + skip."""

    def __init__(self, c_in: int, c_out: int, emb_dim: int, dropout: float) -> None:
        super().__init__()
        self.in_layers = nn.Sequential(_norm(c_in), nn.SiLU(), nn.Conv1d(c_in, c_out, 3, padding=1))
        self.emb = nn.Sequential(nn.SiLU(), nn.Linear(emb_dim, 2 * c_out))
        self.out_norm = _norm(c_out)
        self.out_layers = nn.Sequential(nn.SiLU(), nn.Dropout(dropout), nn.Conv1d(c_out, c_out, 3, padding=1))
        self.skip: nn.Module = nn.Identity() if c_in == c_out else nn.Conv1d(c_in, c_out, 1)

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:  # x [B, c_in, L], emb [B, E]
        h = self.in_layers(x)  # [B, c_out, L]
        scale, shift = self.emb(emb)[:, :, None].chunk(2, dim=1)  # [B, c_out, 1] each
        h = self.out_norm(h) * (1 + scale) + shift
        out: torch.Tensor = self.out_layers(h) + self.skip(x)
        return out


class Attention(nn.Module):
    """Self-attention over the latent length (middle block)."""

    def __init__(self, c: int, heads: int = 4) -> None:
        super().__init__()
        self.norm = _norm(c)
        self.mha = nn.MultiheadAttention(c, heads, batch_first=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [B, C, L]
        h = self.norm(x).transpose(1, 2)  # [B, L, C]
        out: torch.Tensor = x + self.mha(h, h, h, need_weights=False)[0].transpose(1, 2)
        return out


class UNet1D(nn.Module):
    """eps_theta(x_t, t, c): [B, Cz, Lz], [B], [B, cond_dim] -> [B, Cz, Lz]."""

    def __init__(self, cfg: UNetConfig, latent_channels: int, cond_dim: int) -> None:
        super().__init__()
        ch, e = cfg.channels, 4 * cfg.time_dim
        self.time_dim = cfg.time_dim
        self.time_mlp = nn.Sequential(nn.Linear(cfg.time_dim, e), nn.SiLU(), nn.Linear(e, e))
        self.cond_mlp = nn.Sequential(nn.Linear(cond_dim, e), nn.SiLU(), nn.Linear(e, e))
        self.inp = nn.Conv1d(latent_channels, ch[0], 3, padding=1)
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        skips, c = [ch[0]], ch[0]
        for i, c_out in enumerate(ch):
            for _ in range(cfg.blocks):
                self.down.append(ResBlock(c, c_out, e, cfg.dropout))
                c = c_out
                skips.append(c)
            last = i == len(ch) - 1
            self.downsample.append(nn.Identity() if last else nn.Conv1d(c, c, 4, 2, 1))  # L -> L/2
            if not last:
                skips.append(c)
        self.mid1 = ResBlock(c, c, e, cfg.dropout)
        self.mid_attn: nn.Module = Attention(c) if cfg.attention else nn.Identity()
        self.mid2 = ResBlock(c, c, e, cfg.dropout)
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for i, c_out in reversed(list(enumerate(ch))):
            for _ in range(cfg.blocks + 1):
                self.up.append(ResBlock(c + skips.pop(), c_out, e, cfg.dropout))
                c = c_out
            self.upsample.append(
                nn.Identity() if i == 0 else nn.Sequential(nn.Upsample(scale_factor=2), nn.Conv1d(c, c, 3, padding=1))
            )
        self.out = nn.Sequential(_norm(c), nn.SiLU(), nn.Conv1d(c, latent_channels, 3, padding=1))
        final = self.out[-1]
        if isinstance(final, nn.Conv1d) and final.bias is not None:
            nn.init.zeros_(final.weight)  # the untrained net predicts zero noise
            nn.init.zeros_(final.bias)
        self.levels, self.blocks = len(ch), cfg.blocks

    def forward(self, x: torch.Tensor, t: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        return self.forward_embedded(x, t, self.cond_mlp(cond))

    def forward_embedded(self, x: torch.Tensor, t: torch.Tensor, cond_emb: torch.Tensor) -> torch.Tensor:
        """:meth:`forward` with ``cond_mlp(cond)`` [B, E] given: computed once per sample, not once per step."""
        emb = self.time_mlp(sinusoidal_embedding(t, self.time_dim)) + cond_emb  # [B, E]
        h = self.inp(x)  # [B, ch0, Lz]
        hs = [h]
        blocks = iter(self.down)
        for level in range(self.levels):
            for _ in range(self.blocks):
                h = next(blocks)(h, emb)
                hs.append(h)
            if level < self.levels - 1:
                h = self.downsample[level](h)  # [B, c, L / 2]
                hs.append(h)
        h = self.mid2(self.mid_attn(self.mid1(h, emb)), emb)
        ups = iter(self.up)
        for j in range(self.levels):
            for _ in range(self.blocks + 1):
                h = next(ups)(torch.cat([h, hs.pop()], dim=1), emb)
            h = self.upsample[j](h)  # [B, c, 2L] except at the top
        out: torch.Tensor = self.out(h)
        return out
