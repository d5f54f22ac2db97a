"""Per-pair tensors computed once per diffusion run: VAE latents and frozen image features."""

from __future__ import annotations

import numpy as np
import torch
from torch.utils.data import Dataset

from sovkit.vtsyn.models.condition import ImageEncoder
from sovkit.vtsyn.models.texture import band_log_power
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training.data import PairBatches, make_loader


class CachedPairs(Dataset[dict[str, torch.Tensor]]):
    """Cached per-pair tensors (latents, frozen features) with, on request, the images from disk."""

    def __init__(self, base: PairBatches, tensors: dict[str, torch.Tensor], images: bool) -> None:
        self.base, self.tensors, self.images = base, tensors, images
        self.speed = torch.from_numpy(base.speeds())

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, items: list[int]) -> dict[str, torch.Tensor]:  # type: ignore[override]
        out = {k: v[items] for k, v in self.tensors.items()}
        out["speed"] = self.speed[items]
        if self.images:
            self.base.tactile = False
            out["image"] = self.base[items]["image"]
        return out


@torch.no_grad()
def encode_all(
    vae: TactileVAE,
    encoder: ImageEncoder | None,
    ds: PairBatches,
    workers: int,
    device: torch.device,
    *,
    cuts: list[int] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Latent means [N, Cz, Lz] of every pair (dataset order), with an encoder image features [N, dim], and with
    ``cuts`` the band log power of the reconstruction error [N, 3, B] (texture.band_log_power)."""
    ds.images = encoder is not None
    loader = make_loader(ds, len(ds), 64, shuffle=False, drop_last=False, workers=workers)
    lat, feat, err = [], [], []
    for batch in loader:
        x = batch["tactile"].to(device)
        z = vae.encoder(x)[0]
        lat.append(z.float().cpu())
        if encoder is not None:
            feat.append(encoder(batch["image"].to(device)).float().cpu())
        if cuts is not None:
            err.append(band_log_power((x - vae.decoder(z)).float().cpu().numpy(), cuts))
    ds.images = True
    errors = np.concatenate(err) if err else np.zeros((0, 3, 0))
    return torch.cat(lat), torch.cat(feat) if feat else torch.zeros(0), errors
