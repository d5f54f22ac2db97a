"""Conv building blocks shared by the baselines and the classifier: a strided encoder, an upsampling decoder."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn


def _norm(kind: str, channels: int) -> nn.Module:
    if kind == "batch":
        return nn.BatchNorm1d(channels)
    if kind == "group":
        return nn.GroupNorm(min(8, channels), channels)
    return nn.Identity()


class ConvEncoder(nn.Module):
    """[B, 3, L] -> [B, channels[-1]]: Conv1d(stride 2)-norm-activation blocks, then a mean over length."""

    def __init__(self, channels: Sequence[int], kernel: int = 5, norm: str = "batch", slope: float = 0.0,
                 in_channels: int = 3) -> None:  # fmt: skip
        super().__init__()
        layers: list[nn.Module] = []
        c = in_channels
        for out in channels:
            act: nn.Module = nn.LeakyReLU(slope) if slope > 0 else nn.ReLU()
            layers += [nn.Conv1d(c, out, kernel, stride=2, padding=kernel // 2), _norm(norm, out), act]
            c = out
        self.net = nn.Sequential(*layers)
        self.out_dim = c

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h: torch.Tensor = self.net(x)  # [B, C, L / 2^k]
        return h.mean(dim=2)  # [B, C]


class ConvDecoder(nn.Module):
    """[B, in_dim] -> [B, 3, length] in (-1, 1): Linear to [C0, length / 2^k], k x (upsample x2, conv, BN, ReLU)."""

    def __init__(self, in_dim: int, channels: Sequence[int], length: int, out_channels: int = 3) -> None:
        super().__init__()
        k = len(channels)
        if length % 2**k:
            raise ValueError(f"window length {length} is not divisible by 2^{k} (the decoder's upsampling)")
        self.c0, self.l0 = channels[0], length // 2**k
        self.fc = nn.Linear(in_dim, channels[0] * self.l0)
        layers: list[nn.Module] = []
        c = channels[0]
        for out in channels:
            layers += [nn.Upsample(scale_factor=2), nn.Conv1d(c, out, 5, padding=2), nn.BatchNorm1d(out), nn.ReLU()]
            c = out
        layers += [nn.Conv1d(c, out_channels, 5, padding=2), nn.Tanh()]
        self.net = nn.Sequential(*layers)

    def forward(self, h: torch.Tensor) -> torch.Tensor:
        x = self.fc(h).view(-1, self.c0, self.l0)  # [B, C0, L0]
        out: torch.Tensor = self.net(x)  # [B, 3, L]
        return out
