"""Confidence intervals of the evaluation figures, resampling whole road stretches (units).

Neighbouring windows are not independent: keyframes every ~2 m with 19.4 m windows share ~90 %
of their road, so resampling windows one by one gives intervals that are far too narrow. Each
window therefore carries a **unit**, the cluster it belongs to (:func:`units_of`: the split
unit of :mod:`sovkit.alignment.dataset`, a (log, segment) pair), and the resampling draws
whole units:

- :func:`bootstrap`: percentile cluster bootstrap, ``resamples`` draws of as many units as
  there are, with replacement (RMSE, freq ssim, the classification scores: means of
  per-window values, which duplicates leave unbiased).
- :func:`half_sampling`: for the Fréchet distance, which duplicated rows inflate (its
  finite-sample bias grows as the number of distinct rows falls, ~63 % of n in a resample with
  replacement: two sets from one Gaussian, n 150, d 64, have FID 15.0 and a with-replacement
  "95 % interval" of [24.4, 30.0]). Half of the units are drawn
  *without* replacement and the figure recomputed on that half. Half-samples without
  replacement have, to first order, the variance of the full-set estimate (the finite-population
  factor 1 - m/n is 1/2 at m = n/2: McCarthy's half-sampling), but the FID of a subset is
  biased upward (finite-sample bias ~ trace terms / n, twice as large at n/2). The interval is
  therefore the half-sample distribution shifted so that its median sits on the full-set FID:
  ``[value + q_lo - median, value + q_hi - median]``, which always contains the point.

With ``units=None`` every window is its own unit (the behaviour before units existed).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

Statistic = Callable[[npt.NDArray[np.int64]], float]


@dataclass(frozen=True)
class Estimate:
    """A figure with its interval (``level`` two-sided, e.g. 0.95)."""

    value: float
    low: float
    high: float
    n: int  # windows it was computed on
    units: int = 0  # units resampled (n when windows were resampled one by one)

    def as_dict(self) -> dict[str, float | int | None]:
        def f(x: float) -> float | None:
            return None if math.isnan(x) else round(x, 6)

        return {"value": f(self.value), "low": f(self.low), "high": f(self.high), "n": self.n, "units": self.units}

    def overlaps(self, other: Estimate) -> bool:
        """True when the two intervals overlap (the models cannot be told apart at this level)."""
        return not (self.high < other.low or other.high < self.low)


def units_of(rows: Sequence[Mapping[str, Any]], *, segment_m: float | None = None) -> npt.NDArray[np.int64]:
    """Unit id [n] of each dataset row: its (log, segment) pair, numbered in order of appearance.

    The log is the row's ``source_sha256`` (``source``, the file name, where that is missing);
    the segment is the row's ``segment`` column, set by the splitter
    (:func:`sovkit.alignment.dataset.split_column`): ``floor(s0_m / segment_m)`` of a dataset
    split by segment, 0 for every row of one split by drive, so there the units are the drives.
    ``segment_m`` recomputes the segment as ``floor(s0_m / segment_m)`` instead, e.g. to cut a
    drive-split test set with few drives into 200 m stretches (neighbouring stretches then share
    the ~19 m of road of the windows that straddle their border: a little optimistic).
    """
    ids: dict[tuple[str, int], int] = {}
    out = np.empty(len(rows), np.int64)
    for i, r in enumerate(rows):
        log = str(r.get("source_sha256") or r["source"])
        seg = int(r.get("segment") or 0) if segment_m is None else math.floor(float(r["s0_m"]) / segment_m)
        out[i] = ids.setdefault((log, seg), len(ids))
    return out


class _Units:
    """Windows grouped by unit, to draw index arrays of whole units."""

    def __init__(self, units: npt.ArrayLike | None, n: int) -> None:
        u = np.arange(n, dtype=np.int64) if units is None else np.asarray(units)
        if u.shape != (n,):
            raise ValueError(f"units has shape {u.shape}, expected ({n},): one unit id per window")
        _, codes = np.unique(u, return_inverse=True)
        self.order = np.argsort(codes, kind="stable")  # windows sorted by unit
        self.counts = np.bincount(codes)  # [k] windows per unit
        self.starts = np.concatenate([[0], np.cumsum(self.counts)[:-1]])
        self.k = len(self.counts)

    def indices(self, drawn: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        """Window indices of the drawn units (each as often as drawn)."""
        lengths = self.counts[drawn]
        offsets = np.repeat(self.starts[drawn] - np.cumsum(lengths) + lengths, lengths)
        return np.asarray(self.order[offsets + np.arange(lengths.sum())], np.int64)


def _percentiles(draws: list[float], level: float) -> tuple[float, float, float] | None:
    d = np.asarray(draws, np.float64)
    d = d[np.isfinite(d)]
    if not len(d):
        return None
    lo, mid, hi = np.percentile(d, [50 * (1 - level), 50, 50 * (1 + level)])
    return float(lo), float(mid), float(hi)


def bootstrap(statistic: Statistic, n: int, *, units: npt.ArrayLike | None = None, resamples: int = 200,
              level: float = 0.95, seed: int = 0) -> Estimate:  # fmt: skip
    """``statistic(indices)`` on all ``n`` windows and on ``resamples`` cluster-bootstrap resamples.

    A resample draws as many units as ``units`` holds, with replacement, and takes all windows of
    each drawn unit (so its size varies with unequal units). The interval is the (1-level)/2 and
    (1+level)/2 percentiles of the resampled values (NaN resamples, e.g. a degenerate set, are
    dropped); NaN with fewer than two units. ``units=None``: each window is its own unit, and
    the draws are exactly those of the plain window bootstrap.
    """
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    groups = _Units(units, n)
    value = statistic(np.arange(n, dtype=np.int64))
    if resamples <= 0 or groups.k < 2:
        return Estimate(value, math.nan, math.nan, n, groups.k)
    rng = np.random.default_rng(seed)
    draws = [statistic(groups.indices(rng.integers(0, groups.k, groups.k))) for _ in range(resamples)]
    q = _percentiles(draws, level)
    return Estimate(value, q[0], q[2], n, groups.k) if q else Estimate(value, math.nan, math.nan, n, groups.k)


def half_sampling(statistic: Statistic, n: int, *, units: npt.ArrayLike | None = None, resamples: int = 200,
                  level: float = 0.95, seed: int = 0, floor: float | None = None) -> Estimate:  # fmt: skip
    """Interval by half-samples of units without replacement, centred on the full-set value.

    Each resample draws m = floor(k/2) of the k units without replacement; the deviations of
    the resampled values from their median, times sqrt(m / (k - m)) (1 for even k: the
    finite-population scaling of a subset's variance to the full set's), are added to the
    full-set value. For statistics that duplicates bias (the Fréchet distance) and whose
    subset value is biased (FID at n/2 is larger than at n): the median shift removes that bias
    from the interval, and ``low <= value <= high`` always holds. NaN with fewer than two units.
    ``floor``: the least value the statistic can take (0 for a distance): ``low`` is clipped to it.
    """
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    groups = _Units(units, n)
    value = statistic(np.arange(n, dtype=np.int64))
    if resamples <= 0 or groups.k < 2 or math.isnan(value):
        return Estimate(value, math.nan, math.nan, n, groups.k)
    m = groups.k // 2
    scale = math.sqrt(m / (groups.k - m))
    rng = np.random.default_rng(seed)
    draws = [statistic(np.sort(groups.indices(rng.permutation(groups.k)[:m]))) for _ in range(resamples)]
    q = _percentiles(draws, level)
    if q is None:
        return Estimate(value, math.nan, math.nan, n, groups.k)
    lo, mid, hi = q
    low = value + scale * (lo - mid)
    if floor is not None:  # a statistic that cannot go below it (a distance: 0), e.g. with few units
        low = max(low, floor)
    return Estimate(value, low, value + scale * (hi - mid), n, groups.k)


def mean_of(values: npt.NDArray[np.float64]) -> Statistic:
    """Statistic: mean of per-window values."""
    return lambda idx: float(values[idx].mean())


def root_mean_of(values: npt.NDArray[np.float64]) -> Statistic:
    """Statistic: square root of the mean of per-window values (RMSE from per-window MSE)."""
    return lambda idx: float(np.sqrt(values[idx].mean()))
