"""Distribution metrics for synthetic windows (numpy only).

The paper's freq-ssim is written 1 - sum|Y||Y'| / (|Y| |Y'|) yet read as "higher is better";
we implement it as the cosine similarity of rfft magnitudes (docs/physics.md §2). Each
channel's mean is removed first: the radial mean is the centripetal v^2/r, which would
otherwise dominate every spectrum and make all windows look alike.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

Array = npt.NDArray[np.floating]


def magnitude_spectrum(x: Array) -> Array:
    """[N, C, L] -> [N, C, L//2+1] |rfft| of the mean-removed windows."""
    x = np.asarray(x, dtype=np.float64)
    return np.abs(np.fft.rfft(x - x.mean(axis=-1, keepdims=True), axis=-1))


def _cos(a: Array, b: Array) -> Array:
    den = np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
    return np.asarray((a * b).sum(-1) / den, dtype=np.float64)


def freq_similarity(real: Array, synthetic: Array) -> float:
    """Mean over windows and channels of the cosine similarity of |rfft| (window i against window i)."""
    return float(_cos(magnitude_spectrum(real), magnitude_spectrum(synthetic)).mean())


def per_road_spectral_match(real: Array, synthetic: Array, roads: Sequence[str]) -> dict[str, float]:
    """Per road type: cosine similarity of the mean |rfft| of its real and its synthetic windows (channel mean)."""
    r, s = magnitude_spectrum(real), magnitude_spectrum(synthetic)
    labels = np.asarray(roads)
    return {
        str(road): float(_cos(r[labels == road].mean(0), s[labels == road].mean(0)).mean())
        for road in sorted(set(labels.tolist()))
    }


def rmse(real: Array, synthetic: Array) -> float:
    """Pointwise RMSE (dominated by the random patch-pulse phase; see docs/physics.md §5)."""
    return float(np.sqrt(np.mean((np.asarray(real, np.float64) - np.asarray(synthetic, np.float64)) ** 2)))
