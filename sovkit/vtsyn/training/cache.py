"""Per-pair tensors computed once per diffusion run: VAE latents and frozen image features."""

from __future__ import annotations

from collections.abc import Callable, Iterable

import numpy as np
import torch
from torch.utils.data import Dataset

from sovkit.vtsyn.models.condition import ImageEncoder
from sovkit.vtsyn.models.texture import band_log_power
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.training.data import BatchAssembly, PairBatches, make_loader


class CachedPairs(Dataset[dict[str, torch.Tensor]]):
    """Cached per-pair tensors (latents, frozen features) with, on request, the images from disk."""

    def __init__(
        self, base: PairBatches | None, tensors: dict[str, torch.Tensor], images: bool, speeds: np.ndarray | None = None
    ) -> None:
        if images and base is None:
            raise ValueError("CachedPairs: images need the dataset directory")
        self.base, self.tensors, self.images = base, tensors, images
        self.speed = torch.from_numpy(base.speeds() if speeds is None else np.asarray(speeds, np.float32))  # type: ignore[union-attr]

    def __len__(self) -> int:
        return len(self.speed)

    def __getitem__(self, items: list[int]) -> dict[str, torch.Tensor]:  # type: ignore[override]
        out = {k: v[items] for k, v in self.tensors.items()}
        out["speed"] = self.speed[items]
        if self.images and self.base is not None:
            self.base.tactile = False
            out["image"] = self.base[items]["image"]
        return out


@torch.no_grad()
def encode_all(
    vae: TactileVAE,
    encoder: ImageEncoder | None,
    ds: BatchAssembly,
    workers: int,
    device: torch.device,
    *,
    cuts: list[int] | None = None,
    batches: Callable[[], Iterable[dict[str, torch.Tensor]]] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Latent means [N, Cz, Lz] of every pair (dataset order), with an encoder image features [N, dim], and with
    ``cuts`` the band log power of the reconstruction error [N, 3, B] (texture.band_log_power).

    ``ds`` is a :class:`PairBatches`, or with ``batches`` (an ordered pass over shards) the assembly it uses."""
    ds.images = encoder is not None
    cuda = device.type == "cuda"
    if batches is not None:
        loader: Iterable[dict[str, torch.Tensor]] = batches()
    elif isinstance(ds, PairBatches):
        loader = make_loader(ds, len(ds), 64, shuffle=False, drop_last=False, workers=workers, pin_memory=cuda)
    else:
        raise TypeError("encode_all: a BatchAssembly without a dataset needs batches")
    lat, feat, err = [], [], []
    for batch in loader:
        x = batch["tactile"].to(device, non_blocking=cuda)
        z = vae.encoder(x)[0]
        lat.append(z.float().cpu())
        if encoder is not None:
            feat.append(encoder(batch["image"].to(device, non_blocking=cuda)).float().cpu())
        if cuts is not None:
            err.append(band_log_power((x - vae.decoder(z)).float().cpu().numpy(), cuts))
    ds.images = True
    errors = np.concatenate(err) if err else np.zeros((0, 3, 0))
    return torch.cat(lat), torch.cat(feat) if feat else torch.zeros(0), errors
