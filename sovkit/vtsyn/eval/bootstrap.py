"""Percentile bootstrap confidence intervals: resample windows with replacement, recompute the figure."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt


@dataclass(frozen=True)
class Estimate:
    """A figure with its bootstrap interval (``level`` two-sided, e.g. 0.95)."""

    value: float
    low: float
    high: float
    n: int  # windows it was computed on

    def as_dict(self) -> dict[str, float | int | None]:
        def f(x: float) -> float | None:
            return None if math.isnan(x) else round(x, 6)

        return {"value": f(self.value), "low": f(self.low), "high": f(self.high), "n": self.n}

    def overlaps(self, other: Estimate) -> bool:
        """True when the two intervals overlap (the models cannot be told apart at this level)."""
        return not (self.high < other.low or other.high < self.low)


def bootstrap(statistic: Callable[[npt.NDArray[np.int64]], float], n: int, *, resamples: int = 200,
              level: float = 0.95, seed: int = 0) -> Estimate:  # fmt: skip
    """``statistic(indices)`` on all ``n`` windows and on ``resamples`` resamples of them.

    The interval is the (1-level)/2 and (1+level)/2 percentiles of the resampled values
    (NaN resamples, e.g. a Fréchet distance of a degenerate set, are dropped).
    """
    if n == 0:
        return Estimate(math.nan, math.nan, math.nan, 0)
    value = statistic(np.arange(n, dtype=np.int64))
    if resamples <= 0:
        return Estimate(value, math.nan, math.nan, n)
    rng = np.random.default_rng(seed)
    draws = np.asarray([statistic(rng.integers(0, n, n)) for _ in range(resamples)], np.float64)
    draws = draws[np.isfinite(draws)]
    if not len(draws):
        return Estimate(value, math.nan, math.nan, n)
    lo, hi = np.percentile(draws, [50 * (1 - level), 50 * (1 + level)])
    return Estimate(value, float(lo), float(hi), n)


def mean_of(values: npt.NDArray[np.float64]) -> Callable[[npt.NDArray[np.int64]], float]:
    """Statistic: mean of per-window values."""
    return lambda idx: float(values[idx].mean())


def root_mean_of(values: npt.NDArray[np.float64]) -> Callable[[npt.NDArray[np.int64]], float]:
    """Statistic: square root of the mean of per-window values (RMSE from per-window MSE)."""
    return lambda idx: float(np.sqrt(values[idx].mean()))
