"""torch ``Dataset`` over a paired dataset directory (imports torch and torchvision lazily)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.alignment.dataset import PairedDataset


class TorchPairedDataset:
    """``(image [3, H, W] float in [0, 1], tactile [3, L] float32, row)`` for a torch DataLoader.

    ``scale`` divides the tactile windows (the VAE's tanh output wants [-1, 1]); images are
    decoded with Pillow and resized to ``image_size``.
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        image_size: tuple[int, int] = (224, 224),
        scale: float = 1.0,
    ) -> None:
        import torch  # noqa: F401  (fail here, with the import error, if torch is missing)

        self.base = PairedDataset(root, split)
        self.image_size = image_size
        self.scale = scale

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, i: int) -> tuple[Any, Any, dict[str, Any]]:
        import torch
        from PIL import Image

        item = self.base[i]
        img = Image.open(io.BytesIO(item.pop("image"))).convert("RGB").resize(self.image_size[::-1])
        image = torch.from_numpy(np.asarray(img, dtype=np.float32) / 255.0).permute(2, 0, 1)
        tactile = torch.from_numpy(np.asarray(item.pop("tactile"), dtype=np.float32) / self.scale)
        return image, tactile, item
