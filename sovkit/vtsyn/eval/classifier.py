"""The road-type classifier (the paper's downstream task): a 1D CNN over raw windows in m/s².

Its input normalisation is part of the model (buffers): each channel's mean is removed (the
radial mean is the centripetal v²/r, docs/physics.md §1) and the rest divided by a per-channel
scale from the windows it was trained on (``normalize: dataset``) or by each window's own
standard deviation (``window``: amplitude-free, i.e. blind to the speed). Real and synthetic
windows go through the same path. The penultimate layer is the feature space of FID.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from sovkit.vtsyn.baselines.config import ClassifierConfig
from sovkit.vtsyn.baselines.nets import ConvEncoder
from sovkit.vtsyn.training.distributed import Noise


class RoadCNN(nn.Module):
    """[B, 3, L] m/s² -> logits [B, classes]; ``features`` gives the penultimate layer [B, features]."""

    def __init__(self, cfg: ClassifierConfig, classes: int) -> None:
        super().__init__()
        self.window_norm, self.n_features = cfg.normalize == "window", cfg.features
        self.register_buffer("scale", torch.ones(3))
        self.encoder = ConvEncoder(cfg.channels, kernel=cfg.kernel, norm="batch")
        self.penultimate = nn.Sequential(nn.Linear(self.encoder.out_dim, cfg.features), nn.ReLU())
        self.head = nn.Sequential(nn.Dropout(cfg.dropout), nn.Linear(cfg.features, classes))

    def prepare(self, x: torch.Tensor) -> torch.Tensor:
        x = x - x.mean(dim=2, keepdim=True)  # [B, 3, L]
        if self.window_norm:
            return x / x.std(dim=2, keepdim=True).clamp_min(1e-6)
        return x / self.scale[None, :, None]  # type: ignore[index]

    def features(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.penultimate(self.encoder(self.prepare(x)))
        return out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        out: torch.Tensor = self.head(self.features(x))
        return out


def fit_scale(windows: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Per-channel std of the mean-removed windows (at most 2,000 evenly spaced) [3]."""
    idx = np.linspace(0, len(windows) - 1, min(len(windows), 2000)).astype(np.int64)
    x = np.asarray(windows[idx], np.float64)
    x = x - x.mean(axis=2, keepdims=True)
    scale: npt.NDArray[np.float32] = np.maximum(x.transpose(1, 0, 2).reshape(3, -1).std(axis=1), 1e-6).astype(
        np.float32
    )
    return scale


class ClassifierObjective(nn.Module):
    """Cross-entropy of the road type."""

    def __init__(self, model: RoadCNN) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict[str, torch.Tensor], noise: Noise) -> torch.Tensor:
        return nn.functional.cross_entropy(self.model(batch["tactile"]).float(), batch["label"])


class ArrayBatches(torch.utils.data.Dataset[dict[str, torch.Tensor]]):
    """In-memory tensors; ``ds[[i, j, ...]]`` -> one batch dict (for ``make_loader``)."""

    def __init__(self, tensors: dict[str, torch.Tensor]) -> None:
        self.tensors = tensors
        self.n = len(next(iter(tensors.values())))

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, items: Sequence[int]) -> dict[str, torch.Tensor]:  # type: ignore[override]
        idx = torch.as_tensor(list(items), dtype=torch.long)
        return {k: v[idx] for k, v in self.tensors.items()}


@torch.no_grad()
def apply(model: RoadCNN, windows: npt.NDArray[np.float32],
          batch: int = 256) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float32]]:  # fmt: skip
    """Predicted classes [N] and penultimate features [N, F] of windows [N, 3, L] m/s², on the model's device."""
    model.eval()
    device = next(model.parameters()).device
    preds, feats = [], []
    for i in range(0, len(windows), batch):
        x = torch.from_numpy(np.ascontiguousarray(windows[i : i + batch], dtype=np.float32)).to(device)
        f = model.features(x)
        feats.append(f.float().cpu().numpy())
        preds.append(model.head(f).argmax(dim=1).cpu().numpy())
    if not feats:
        return np.zeros(0, np.int64), np.zeros((0, model.n_features), np.float32)
    return np.concatenate(preds).astype(np.int64), np.concatenate(feats).astype(np.float32)
