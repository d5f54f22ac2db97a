"""The baselines a reviewer asks for first (issue 29, item 6): what a generator must beat to have learnt the road.

- ``nearest-neighbour``: retrieval, no generation: the window of the train pair whose image is
  nearest (Euclidean, standardised features) in the vtSyn run's condition-encoder feature space.
  For the train split itself a pair's own window and those overlapping it are left out, else it
  would find itself.
- ``class-mean``: the mean train window of the pair's true road type: all a model that knows only
  the class can give (the pointwise-optimal guess for RMSE, with no contact-patch pulse left,
  since their wheel phases are random).
- ``vtsyn-shuffled``: the vtSyn run with the image conditions permuted among the split's pairs
  (each keeps its own speed): the control. Whatever vtSyn beats it by comes from the image.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sovkit.vtsyn.eval.samples_io import Samples

if TYPE_CHECKING:
    from sovkit.vtsyn.sampling.cache import SynthCache

F32 = npt.NDArray[np.float32]
SIMPLE = ("nearest-neighbour", "class-mean", "vtsyn-shuffled")


def class_mean(train: Samples, rows: Sequence[dict[str, Any]]) -> Samples:
    """Per row: the mean of the train windows of its road type (zeros for a road type train lacks)."""
    roads = np.asarray([str(r.get("road_type") or "") for r in train.rows])
    means = {str(c): train.windows[roads == c].mean(axis=0) for c in np.unique(roads)}
    zero = np.zeros(train.windows.shape[1:], np.float32)
    out = np.stack([means.get(str(r.get("road_type") or ""), zero) for r in rows]) if rows else train.windows[:0]
    return Samples(out.astype(np.float32), [{**r, "model": "class-mean", "sampler": "direct"} for r in rows])


def nearest_neighbour(train: Samples, train_features: F32, rows: Sequence[dict[str, Any]], features: F32, *,
                      leave_out_m: float | None = None) -> Samples:  # fmt: skip
    """Per row: the train window whose image features are nearest (Euclidean, standardised by the train set).

    ``leave_out_m`` (the rows are train rows): a row's own pair and every train pair of the same
    drive within that many metres (windows sharing road with it) are not candidates.
    """
    mu, sd = train_features.mean(0), train_features.std(0) + 1e-6
    a, b = ((train_features - mu) / sd).astype(np.float32), ((features - mu) / sd).astype(np.float32)
    d = (b * b).sum(1)[:, None] - 2 * b @ a.T + (a * a).sum(1)[None, :]  # [n_query, n_train]
    if leave_out_m is not None:
        src_q, src_t = (np.asarray([str(r.get("source")) for r in rr]) for rr in (rows, train.rows))
        s_q, s_t = (np.asarray([float(r.get("s0_m") or 0.0) for r in rr]) for rr in (rows, train.rows))
        near = (src_q[:, None] == src_t[None, :]) & (np.abs(s_q[:, None] - s_t[None, :]) < leave_out_m)
        d = np.where(near & ~near.all(axis=1, keepdims=True), np.inf, d)
    pick = d.argmin(axis=1)
    meta = {"model": "nearest-neighbour", "sampler": "direct"}
    return Samples(train.windows[pick].astype(np.float32), [{**r, **meta} for r in rows])


def permutation(n: int, seed: int) -> npt.NDArray[np.int64]:
    """A seeded derangement of n (one random n-cycle: no pair keeps its own condition) for n >= 2."""
    order = np.random.default_rng([seed, 29]).permutation(n)
    p = np.empty(n, np.int64)
    p[order] = np.roll(order, -1)
    return p


def image_features(run: Path, dataset: Path, *splits: Sequence[dict[str, Any]], device: str = "cpu",
                   cache: SynthCache | None = None) -> list[F32]:  # fmt: skip
    """The vtSyn run's condition-encoder features [N, dim] of each list of rows' images (the run loaded once;
    with ``cache`` the features too, shared with the run's synthesis)."""
    from sovkit.vtsyn.sampling.cache import SynthCache

    cache = cache or SynthCache(device)
    feats = (cache.features(run, [dataset / str(r["image"]) for r in rows]) for rows in splits)
    return [f.cpu().numpy().astype(np.float32) for f in feats]
