"""The condition: ResNet18 on the camera image (last layer -> 256-d), plus the keyframe speed.

ImageNet weights cannot be downloaded at run time: ``condition.weights`` takes a local
torchvision ``resnet18`` state_dict file; otherwise the encoder starts from random init and
(``condition.pretrain``) is first trained on the dataset's own road_type x lighting labels.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from sovkit.alignment.dataset import sha256_file
from sovkit.errors import ConfigError
from sovkit.vtsyn.models.layers import sinusoidal_embedding

SPEED_UNIT = 0.1  # m/s per embedding "step": 0-40 m/s -> 0-400, well inside the sinusoid periods


class ImageEncoder(nn.Module):
    """torchvision ResNet18 with ``fc`` replaced by Linear(512, dim): [B, 3, H, W] -> [B, dim]."""

    def __init__(self, dim: int = 256) -> None:
        super().__init__()
        from torchvision.models import resnet18

        self.net = resnet18(weights=None)
        self.net.fc = nn.Linear(self.net.fc.in_features, dim)
        self.dim = dim

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.net(images)
        return out


def load_backbone(encoder: ImageEncoder, path: str | Path) -> str:
    """Load a torchvision resnet18 state_dict (its 1000-class ``fc`` is dropped); returns a description."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"condition.weights: {p} is not a file")
    try:
        state = torch.load(p, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise ConfigError(f"condition.weights: {p}: not a torch state_dict ({exc})") from exc
    if isinstance(state, dict) and "state_dict" in state:
        state = state["state_dict"]
    state = {k: v for k, v in state.items() if not k.startswith("fc.")}
    missing, unexpected = encoder.net.load_state_dict(state, strict=False)
    missing = [k for k in missing if not k.startswith("fc.")]
    if missing or unexpected:
        raise ConfigError(
            f"condition.weights: {p} is not a resnet18 state_dict "
            f"(missing {missing[:3]}, unexpected {list(unexpected)[:3]})"
        )
    return f"file {p.name} sha256 {sha256_file(p)[:16]}"


class ConditionEmbedding(nn.Module):
    """Image feature [B, dim] (+ speed [B] m/s) -> condition [B, dim]; a learned null for guidance.

    ``keep`` [B] bool: False replaces the whole condition (image and speed) by the null
    vector, which is how classifier-free guidance trains the unconditional model.
    """

    def __init__(self, dim: int, speed: bool) -> None:
        super().__init__()
        self.use_speed = speed
        self.image = nn.Sequential(nn.LayerNorm(dim), nn.Linear(dim, dim))
        self.speed = nn.Sequential(nn.Linear(64, dim), nn.SiLU(), nn.Linear(dim, dim)) if speed else None
        self.null = nn.Parameter(torch.zeros(dim))

    def forward(self, feature: torch.Tensor, speed: torch.Tensor, keep: torch.Tensor | None = None) -> torch.Tensor:
        c: torch.Tensor = self.image(feature)  # [B, dim]
        if self.speed is not None:
            c = c + self.speed(sinusoidal_embedding(speed / SPEED_UNIT, 64, max_period=1000.0))
        if keep is not None:
            c = torch.where(keep[:, None], c, self.null[None, :].to(c.dtype))
        return c


class LabelHead(nn.Module):
    """Encoder + linear classifier over road_type x lighting, for pretraining without ImageNet."""

    def __init__(self, encoder: ImageEncoder, classes: int) -> None:
        super().__init__()
        self.encoder = encoder
        self.head = nn.Sequential(nn.ReLU(), nn.Linear(encoder.dim, classes))

    def loss(self, images: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        logits = self.head(self.encoder(images))  # [B, classes]
        return nn.functional.cross_entropy(logits.float(), labels, ignore_index=-1)
