"""torch datasets over a paired dataset directory: batches read from the memmap and JPEG files.

Nothing is copied whole into memory: the windows stay in ``tactile.npy`` (memory-mapped,
shared by the loader's worker processes) and images are decoded per batch, at reduced size
(PIL ``draft`` lets libjpeg decode at 1/2, 1/4 or 1/8 scale), cropped and resized.
"""

from __future__ import annotations

import io
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
import numpy.typing as npt
import torch
from torch.utils.data import DataLoader, Dataset, DistributedSampler, Sampler

from sovkit.alignment.dataset import PairedDataset
from sovkit.vtsyn.training.transform import TactileTransform, speed_gain, speeds_of

__all__ = [
    "BatchAssembly",
    "EpochLoader",
    "PairBatches",
    "TactileTransform",
    "decode_image",
    "image_loader",
    "make_loader",
    "speed_gain",
    "speeds_of",
]

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def decode_image(path: str | Path | IO[bytes], crop_top: float, size: tuple[int, int]) -> npt.NDArray[np.uint8]:
    """JPEG (file or stream) -> [H, W, 3] uint8: decoded at reduced size (draft), top ``crop_top`` cut, resized."""
    from PIL import Image

    h, w = size
    with Image.open(path) as jpeg:
        need = (w, max(1, round(h / (1 - crop_top))))  # the decoded size must still cover the crop
        jpeg.draft("RGB", need)  # libjpeg decodes at 1/2, 1/4 or 1/8 scale when that is enough
        img = jpeg.convert("RGB")
    iw, ih = img.size
    box = (0, round(ih * crop_top), iw, ih)
    return np.asarray(img.resize((w, h), Image.Resampling.BILINEAR, box=box), dtype=np.uint8)


def images_to_tensor(batch: npt.NDArray[np.uint8]) -> torch.Tensor:
    """[B, H, W, 3] uint8 -> [B, 3, H, W] float, ImageNet-normalised (what torchvision ResNets expect)."""
    x = torch.from_numpy(batch).permute(0, 3, 1, 2).float() / 255.0
    mean = torch.tensor(IMAGENET_MEAN, device=x.device)[None, :, None, None]
    std = torch.tensor(IMAGENET_STD, device=x.device)[None, :, None, None]
    return (x - mean) / std


class ImageFiles(Dataset[torch.Tensor]):
    """``ds[[i, j, ...]]`` -> the images [B, 3, H, W] of those files, decoded as in training (loader workers)."""

    def __init__(self, paths: Sequence[str | Path], crop_top: float, size: tuple[int, int]) -> None:
        self.paths, self.crop_top, self.size = list(paths), crop_top, size

    def __len__(self) -> int:
        return len(self.paths)

    def __getitem__(self, items: Sequence[int]) -> torch.Tensor:  # type: ignore[override]
        return images_to_tensor(np.stack([decode_image(self.paths[i], self.crop_top, self.size) for i in items]))


def image_loader(paths: Sequence[str | Path], crop_top: float, size: tuple[int, int], *, batch: int = 64,
                 workers: int = 0, pin_memory: bool = False) -> Iterable[torch.Tensor]:  # fmt: skip
    """Batches of decoded images in file order, decoded by ``workers`` processes (0: in this one, without
    a DataLoader, which would only add its seed tensor and pin thread)."""
    ds = ImageFiles(paths, crop_top, size)
    order = [list(range(i, min(i + batch, len(ds)))) for i in range(0, len(ds), batch)]
    workers = min(workers, max(0, len(order) - 1))  # one batch: a worker would only add its start-up
    if workers == 0:
        return (ds[o].pin_memory() if pin_memory else ds[o] for o in order)
    return DataLoader(ds, sampler=order, batch_size=None, num_workers=workers, pin_memory=pin_memory)


class BatchAssembly:
    """What a batch holds (tactile through a transform, images with labels) and how it is built from pairs."""

    def __init__(
        self,
        *,
        transform: TactileTransform | None = None,
        tactile: bool = True,
        images: bool = False,
        crop_top: float = 0.4,
        image_size: tuple[int, int] = (64, 64),
        classes: Sequence[str] = (),
    ) -> None:
        self.transform = transform
        self.tactile, self.images = tactile, images
        self.crop_top, self.image_size = crop_top, image_size
        self.classes = {c: i for i, c in enumerate(classes)}

    def wants_road(self) -> bool:
        return self.transform is not None and self.transform.template is not None

    def assemble(
        self,
        rows: Sequence[dict[str, Any]],
        positions: Sequence[int],
        win: npt.NDArray[np.float32] | None,
        road: npt.NDArray[np.float32] | None,
        images: Sequence[str | Path | IO[bytes]] | None,
    ) -> dict[str, torch.Tensor]:
        """One batch dict from its rows, raw windows [B, 3, L] (m/s²) and JPEGs (also for streamed pairs)."""
        speed = speeds_of(rows)
        out = {
            "index": torch.from_numpy(np.asarray([r["id"] for r in rows], dtype=np.int64)),
            "position": torch.as_tensor(list(positions), dtype=torch.long),
            "speed": torch.from_numpy(speed),
        }
        if self.tactile and win is not None:
            if self.transform is not None:
                win = self.transform.to_model(win, speed, road if self.transform.template is not None else None)
            out["tactile"] = torch.from_numpy(np.ascontiguousarray(win, dtype=np.float32))
        if self.images and images is not None:
            imgs = np.stack([decode_image(src, self.crop_top, self.image_size) for src in images])
            out["image"] = images_to_tensor(imgs)
            out["label"] = torch.tensor([self.classes.get(label_of(r), -1) for r in rows], dtype=torch.long)
        return out

    def from_pairs(self, pairs: Sequence[dict[str, Any]]) -> dict[str, torch.Tensor]:
        """A batch of streamed pairs (``stream.read_pairs``: row, position, image bytes, tactile, road)."""
        win = np.stack([p["tactile"] for p in pairs]).astype(np.float32) if self.tactile else None
        road = None
        if win is not None and self.wants_road() and pairs[0]["road"] is not None:
            road = np.stack([p["road"] for p in pairs]).astype(np.float32)
        images = [io.BytesIO(p["image"]) for p in pairs] if self.images else None
        return self.assemble([p["row"] for p in pairs], [p["position"] for p in pairs], win, road, images)


class PairBatches(BatchAssembly, Dataset[dict[str, torch.Tensor]]):
    """``ds[[i, j, ...]]`` -> one batch dict; use with :func:`make_loader` (batch_size=None).

    Keys: ``index`` [B] (dataset ids), ``position`` [B], ``speed`` [B] m/s (the condition speed,
    :func:`speeds_of`), and on request ``tactile`` [B, 3, L] in the models' units
    (``transform.to_model``; raw m/s² without a transform), ``image`` [B, 3, H, W] and
    ``label`` [B] (road_type x lighting class, -1 if unknown).
    """

    def __init__(
        self,
        root: str | Path,
        split: str | None,
        *,
        transform: TactileTransform | None = None,
        tactile: bool = True,
        images: bool = False,
        crop_top: float = 0.4,
        image_size: tuple[int, int] = (64, 64),
        classes: Sequence[str] = (),
    ) -> None:
        super().__init__(transform=transform, tactile=tactile, images=images, crop_top=crop_top,
                         image_size=image_size, classes=classes)  # fmt: skip
        self.base = PairedDataset(root, split)
        self.root = Path(root)

    def __len__(self) -> int:
        return len(self.base)

    def row(self, i: int) -> dict[str, Any]:
        return self.base.rows[self.base.indices[i]]

    def speeds(self) -> npt.NDArray[np.float32]:
        """The condition speed of every pair of this split [N] (dataset order)."""
        return speeds_of([self.row(i) for i in range(len(self))])

    def __getitem__(self, items: Sequence[int]) -> dict[str, torch.Tensor]:  # type: ignore[override]
        rows = [self.row(i) for i in items]
        j = np.asarray([self.base.indices[i] for i in items], dtype=np.int64)
        win = road = None
        if self.tactile:
            order = np.argsort(j)  # memmap reads in file order
            win = np.empty((len(j), *self.base.tactile.shape[1:]), dtype=np.float32)
            win[order] = self.base.tactile[j[order]]
            if self.wants_road() and self.base.road is not None:
                road = np.empty_like(win)
                road[order] = self.base.road[j[order]]
        images = [self.root / r["image"] for r in rows] if self.images else None
        return self.assemble(rows, list(items), win, road, images)


class TorchPairedDataset(Dataset[tuple[torch.Tensor, torch.Tensor, dict[str, Any]]]):
    """Per-item view: ``ds[i]`` -> (image [3, H, W] in [0, 1], tactile [3, L] / scale, row)."""

    def __init__(
        self,
        root: str | Path,
        split: str | None = "train",
        image_size: tuple[int, int] = (224, 224),
        scale: float = 1.0,
    ) -> None:
        self.base = PairedDataset(root, split)
        self.image_size, self.scale = image_size, scale

    def __len__(self) -> int:
        return len(self.base)

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor, dict[str, Any]]:
        row = self.base.rows[self.base.indices[i]]
        img = decode_image(self.base.root / row["image"], 0.0, self.image_size)
        image = torch.from_numpy(img).permute(2, 0, 1).float() / 255.0
        tactile = torch.from_numpy(np.asarray(self.base.tactile[self.base.indices[i]], dtype=np.float32) / self.scale)
        return image, tactile, dict(row)


def label_of(row: dict[str, Any]) -> str:
    """The pretraining label of a pair: road_type x lighting."""
    return f"{row.get('road_type') or 'unknown'}/{row.get('lighting') or 'unknown'}"


class ResumableBatches(Sampler[list[int]]):
    """Batches of a (distributed) sampler's indices for one epoch, skipping the first ``skip`` batches."""

    def __init__(self, sampler: Sampler[int], batch_size: int, skip: int = 0, drop_last: bool = True) -> None:
        self.sampler, self.batch_size, self.skip, self.drop_last = sampler, batch_size, skip, drop_last

    def __iter__(self) -> Iterator[list[int]]:
        idx = list(self.sampler)
        n = len(idx) // self.batch_size * self.batch_size if self.drop_last else len(idx)
        for k, start in enumerate(range(0, n, self.batch_size)):
            if k >= self.skip:
                yield idx[start : start + self.batch_size]

    def __len__(self) -> int:
        n = len(self.sampler)  # type: ignore[arg-type]
        full = n // self.batch_size if self.drop_last else -(-n // self.batch_size)
        return max(0, full - self.skip)


def make_loader(
    ds: Dataset[Any],
    n: int,
    batch_size: int,
    *,
    rank: int = 0,
    world: int = 1,
    seed: int = 0,
    epoch: int = 0,
    skip: int = 0,
    shuffle: bool = True,
    workers: int = 0,
    drop_last: bool = True,
    pin_memory: bool = False,
) -> DataLoader[Any]:
    """A loader of whole batches: DistributedSampler (also for one process), resumable mid-epoch."""
    sampler: DistributedSampler[Any] = DistributedSampler(
        ds, num_replicas=world, rank=rank, shuffle=shuffle, seed=seed, drop_last=drop_last
    )
    sampler.set_epoch(epoch)
    batches = ResumableBatches(sampler, batch_size, skip, drop_last)
    return DataLoader(ds, sampler=batches, batch_size=None, num_workers=workers, pin_memory=pin_memory)


class EpochLoader:
    """One DataLoader for a whole run: ``loader(epoch, skip)`` re-seeds its sampler and returns it.

    The sampler runs in the main process, so setting its epoch and skip between epochs reaches a
    loader whose worker processes persist (``persistent_workers``: started once, not per epoch).
    ``pin_memory`` (for a CUDA device) lets the loop's ``.to(device, non_blocking=True)`` copy
    asynchronously.
    """

    def __init__(
        self,
        ds: Dataset[Any],
        batch_size: int,
        *,
        rank: int = 0,
        world: int = 1,
        seed: int = 0,
        shuffle: bool = True,
        workers: int = 0,
        pin_memory: bool = False,
    ) -> None:
        self.sampler: DistributedSampler[Any] = DistributedSampler(
            ds, num_replicas=world, rank=rank, shuffle=shuffle, seed=seed, drop_last=True
        )
        self.batches = ResumableBatches(self.sampler, batch_size)
        self.loader: DataLoader[Any] = DataLoader(
            ds,
            sampler=self.batches,
            batch_size=None,
            num_workers=workers,
            persistent_workers=workers > 0,
            pin_memory=pin_memory,
        )

    def __call__(self, epoch: int, skip: int) -> DataLoader[Any]:
        self.sampler.set_epoch(epoch)
        self.batches.skip = skip
        return self.loader


def steps_per_epoch(n: int, batch_size: int, world: int) -> int:
    """Optimizer steps in one epoch (DistributedSampler with drop_last, then full batches)."""
    per_rank = n // world if n % world == 0 else -(-(n - world) // world)
    return per_rank // batch_size
