"""Training from webdataset shards (``sov dataset export --format webdataset``), local or ``s3://``.

Why webdataset and not mosaicml-streaming or litdata: both read only their own formats (MDS,
litdata chunks), so the tar shards of the dataset contract (DESIGN.md "Exported datasets")
would need a second export; webdataset reads those tars as they are. Its tar reader and
bounded shuffle buffer are used here; the split of an epoch over ranks and workers is ours,
because webdataset's ``split_by_node`` hands out whole shards, which gives ranks unequal
sample counts (DDP would wait forever on the rank with fewer steps) and no exactly-once epoch.

One epoch, given (seed, epoch, rank, world):

1. the split's shards in index order, permuted by (seed, epoch) when shuffling: a stream of
   the split's N pairs whose positions are known from the index's per-shard counts;
2. rank r takes the contiguous positions ``[r*N//W, (r+1)*N//W)`` (with ``drop_last`` every rank
   ``N//W`` pairs, the last ``N mod W`` dropped, as DistributedSampler does), so it opens only
   its own shards, and every pair goes to exactly one rank;
3. a bounded shuffle buffer seeded by (seed, epoch, rank), then local batches;
4. DataLoader worker w assembles (decodes) batches w, w+n, ... of that one rank stream, and the
   loader hands them out round robin: the batch order is the same for any number of workers.

Resuming mid-epoch replays the same stream and skips the batches already trained on (their
pairs are read, not decoded), so no pair is repeated or skipped.
"""

from __future__ import annotations

import hashlib
import io
import json
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader, IterableDataset, get_worker_info

from sovkit.alignment.dataset import DatasetError
from sovkit.alignment.destination import is_remote, open_read, read_text
from sovkit.alignment.export_wds import FORMAT, INDEX

Pair = dict[str, Any]  # key, position, row, image (JPEG bytes), tactile [3, L], road [3, L] | None


def is_shard_url(dataset: str) -> bool:
    """True when ``dataset`` names a webdataset export (an object-store URL, or a directory with shards.json)."""
    from pathlib import Path

    return is_remote(dataset) or (Path(dataset) / INDEX).exists()


@dataclass(frozen=True)
class Shard:
    url: str
    pairs: int
    first: int  # position of its first pair in the split (index order)


class ShardIndex:
    """``shards.json`` of an export and the sha256 of its ``manifest.json``."""

    def __init__(self, url: str) -> None:
        self.url = url.rstrip("/")
        try:
            self.index: dict[str, Any] = json.loads(read_text(f"{self.url}/{INDEX}"))
        except FileNotFoundError as exc:
            raise DatasetError(f"{url}: no {INDEX}, not a webdataset export (or an unfinished one)") from exc
        if self.index.get("format") != FORMAT:
            raise DatasetError(f"{url}: {INDEX} format {self.index.get('format')!r}, expected {FORMAT!r}")
        self.manifest_sha: str = self.index["dataset_manifest_sha256"]
        self.length = int(self.index["length"])

    def shards(self, split: str) -> list[Shard]:
        entry = self.index["splits"].get(split)
        if entry is None:
            return []
        out, first = [], 0
        for s in entry["shards"]:
            out.append(Shard(f"{self.url}/{s['name']}", int(s["pairs"]), first))
            first += int(s["pairs"])
        return out

    def pairs(self, split: str) -> int:
        return int(self.index["splits"].get(split, {}).get("pairs", 0))


def _seed(*parts: int) -> int:
    return int.from_bytes(hashlib.sha256(":".join(map(str, parts)).encode()).digest()[:8], "little")


def epoch_plan(
    shards: Sequence[Shard], *, seed: int, epoch: int, rank: int, world: int, shuffle: bool, drop_last: bool
) -> list[tuple[Shard, int, int]]:
    """(shard, first pair, end pair) pieces that make rank ``rank``'s part of the epoch's stream."""
    order = list(shards)
    if shuffle:
        perm = np.random.default_rng(_seed(seed, epoch)).permutation(len(order))
        order = [order[i] for i in perm]
    n = sum(s.pairs for s in order)
    lo, hi = (
        (rank * (n // world), (rank + 1) * (n // world)) if drop_last else (n * rank // world, n * (rank + 1) // world)
    )
    out, at = [], 0
    for s in order:
        a, b = max(lo, at), min(hi, at + s.pairs)
        if a < b:
            out.append((s, a - at, b - at))
        at += s.pairs
    return out


def _npy(data: bytes) -> np.ndarray:
    out: np.ndarray = np.load(io.BytesIO(data), allow_pickle=False)
    return out


def read_pairs(pieces: Sequence[tuple[Shard, int, int]], images: bool = True, windows: bool = True) -> Iterator[Pair]:
    """The pairs of the pieces, in order (webdataset's tar reader over fsspec streams)."""
    from webdataset.tariterators import group_by_keys, tar_file_iterator

    def select(name: str) -> bool:
        return (images or not name.endswith(".jpg")) and (windows or not name.endswith(".npy"))

    for shard, start, stop in pieces:
        with open_read(shard.url) as f:
            files = ({**member, "__url__": shard.url} for member in tar_file_iterator(f, select_files=select))
            for k, sample in enumerate(group_by_keys(files)):
                if k >= stop:
                    break
                if k < start:
                    continue
                if "json" not in sample:
                    raise DatasetError(f"{shard.url}: pair {sample.get('__key__')} has no .json member")
                yield {
                    "key": sample["__key__"],
                    "position": shard.first + k,
                    "row": json.loads(sample["json"]),
                    "image": sample.get("jpg"),
                    "tactile": _npy(sample["tactile.npy"]) if "tactile.npy" in sample else None,
                    "road": _npy(sample["road.npy"]) if "road.npy" in sample else None,
                }


class StreamedBatches(IterableDataset[dict[str, torch.Tensor]]):
    """One rank's batches of one epoch, assembled by ``assemble(pairs)`` (see the module docstring)."""

    def __init__(
        self,
        index: ShardIndex,
        split: str,
        batch_size: int,
        assemble: Callable[[list[Pair]], dict[str, torch.Tensor]],
        *,
        seed: int = 0,
        epoch: int = 0,
        skip: int = 0,
        rank: int = 0,
        world: int = 1,
        shuffle: bool = True,
        buffer: int = 1000,
        drop_last: bool = True,
        images: bool = True,
    ) -> None:
        self.index, self.split, self.batch_size, self.assemble = index, split, batch_size, assemble
        self.seed, self.epoch, self.skip, self.rank, self.world = seed, epoch, skip, rank, world
        self.shuffle, self.buffer, self.drop_last, self.images = shuffle, buffer, drop_last, images

    def stream(self) -> Iterator[Pair]:
        """This rank's pairs of the epoch in training order."""
        plan = epoch_plan(self.index.shards(self.split), seed=self.seed, epoch=self.epoch, rank=self.rank,
                          world=self.world, shuffle=self.shuffle, drop_last=self.drop_last)  # fmt: skip
        pairs = read_pairs(plan, images=self.images)
        if not self.shuffle or self.buffer <= 1:
            return pairs
        from webdataset.filters import shuffle

        seed = _seed(self.seed, self.epoch, self.rank)
        shuffled: Iterator[Pair] = iter(shuffle(self.buffer, initial=self.buffer, seed=seed)(pairs))
        return shuffled

    def __iter__(self) -> Iterator[dict[str, torch.Tensor]]:
        info = get_worker_info()
        wid, nw = (0, 1) if info is None else (info.id, info.num_workers)
        batch: list[Pair] = []
        k = 0
        for pair in self.stream():
            batch.append(pair)
            if len(batch) == self.batch_size:
                if k >= self.skip and (k - self.skip) % nw == wid:
                    yield self.assemble(batch)
                batch, k = [], k + 1
        if batch and not self.drop_last and k >= self.skip and (k - self.skip) % nw == wid:
            yield self.assemble(batch)


def stream_loader(ds: StreamedBatches, workers: int) -> DataLoader[Any]:
    """Batches of ``ds`` (already whole: batch_size None), ``workers`` decoding processes."""
    return DataLoader(ds, batch_size=None, num_workers=workers)


def steps_per_epoch(index: ShardIndex, split: str, batch_size: int, world: int) -> int:
    """Optimizer steps in one epoch: every rank has N // world pairs, then full batches."""
    return index.pairs(split) // world // batch_size


def scan(
    index: ShardIndex, split: str, picks: Sequence[int]
) -> tuple[list[dict[str, Any]], np.ndarray, np.ndarray | None]:
    """One ordered pass: every index row of ``split`` and the windows (and road residuals) at positions ``picks``."""
    want = {int(p) for p in picks}
    rows: list[dict[str, Any]] = []
    wins, roads = [], []
    plan = epoch_plan(index.shards(split), seed=0, epoch=0, rank=0, world=1, shuffle=False, drop_last=False)
    for pair in read_pairs(plan, images=False):
        rows.append(pair["row"])
        if pair["position"] in want:
            wins.append(pair["tactile"])
            if pair["road"] is not None:
                roads.append(pair["road"])
    shape = (0, 3, index.length)
    win = np.stack(wins).astype(np.float32) if wins else np.zeros(shape, np.float32)
    road = np.stack(roads).astype(np.float32) if roads else None
    return rows, win, road
