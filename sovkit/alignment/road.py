"""The road's part of the tire signal: the raw signal minus its wheel-synchronous average.

At one speed a window is dominated by what every revolution repeats: the centripetal level
(v²/r), gravity turning once per revolution and the contact-patch pulse (docs/physics.md
§5). With the wheel phase known (patch pulses, :mod:`sovkit.alignment.wheel`), the
time-synchronous average (TSA) over neighbouring revolutions estimates that repeating part:
every sample gets its revolution r and phase φ ∈ [0, 1); per revolution the samples are
binned by phase (``BINS``), and the mean of each bin over revolutions r − ``NEIGHBOURS`` ..
r + ``NEIGHBOURS`` (a window of ~17 revolutions, within which the speed barely changes: a
speed band that follows the drive) is subtracted. What is left is what does not repeat
every revolution: road excitation (the unsprung mass following the road), tread vibration
and noise. Outside wheel segments (stops, lost pulses) the phase is unknown, and the signal
minus its moving mean over ~0.2 s stands in.

``roughness``: the road channel's RMS over a window divided by v² (1/m): the wheel following
a road h(x) feels v² h''(x), so dividing by v² compares roads at any mix of speeds.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.ndimage import uniform_filter1d

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
BINS = 256  # phase bins per revolution
NEIGHBOURS = 8  # revolutions on each side in the average


def road_channel(tactile_t: I64, tactile: F64, pulses: F64, count: I64, seg: I64) -> F64:
    """[n, 3] residual of ``tactile`` after removing the wheel-synchronous average."""
    period = float(np.median(np.diff(tactile_t))) if len(tactile_t) > 1 else 2e6
    out = tactile - uniform_filter1d(tactile, max(round(0.2e9 / period), 3), axis=0, mode="nearest")
    brk = np.flatnonzero(np.diff(seg) != 0) + 1
    t = tactile_t.astype(np.float64)
    for a, b in zip(np.concatenate(([0], brk)).tolist(), np.concatenate((brk, [len(pulses)])).tolist(), strict=True):
        if b - a < 2 * NEIGHBOURS + 2:
            continue
        lo, hi = np.searchsorted(t, [pulses[a], pulses[b - 1]], side="left")
        if hi - lo < 10:
            continue
        rev = np.interp(t[lo:hi], pulses[a:b], count[a:b].astype(np.float64)) - count[a]
        r = np.floor(rev).astype(np.int64)
        phase_bin = np.minimum(((rev - r) * BINS).astype(np.int64), BINS - 1)
        n_rev = int(r.max()) + 1
        cell = r * BINS + phase_bin
        counts = np.bincount(cell, minlength=n_rev * BINS).reshape(n_rev, BINS).astype(np.float64)
        win_n = _window_sum(counts)
        for c in range(tactile.shape[1]):
            sums = np.bincount(cell, weights=tactile[lo:hi, c], minlength=n_rev * BINS).astype(np.float64)
            sums = sums.reshape(n_rev, BINS)
            with np.errstate(invalid="ignore", divide="ignore"):
                avg = _window_sum(sums) / win_n
            out[lo:hi, c] = tactile[lo:hi, c] - np.nan_to_num(avg[r, phase_bin], nan=0.0)
    return np.asarray(out, dtype=np.float64)


def _window_sum(x: F64) -> F64:
    """Sum over revolutions r - NEIGHBOURS .. r + NEIGHBOURS (clipped at the ends) of x [R, B]."""
    cs = np.concatenate((np.zeros((1, x.shape[1])), np.cumsum(x, axis=0)))
    r = np.arange(len(x))
    hi = np.minimum(r + NEIGHBOURS + 1, len(x))
    lo = np.maximum(r - NEIGHBOURS, 0)
    return np.asarray(cs[hi] - cs[lo], dtype=np.float64)


def roughness(window: npt.NDArray[np.floating], speed_mps: float) -> float:
    """RMS of a road-channel window [3, L] (radial axis) over v² (1/m)."""
    x = np.asarray(window[0], dtype=np.float64)
    return float(np.sqrt(np.mean((x - x.mean()) ** 2)) / max(speed_mps, 0.5) ** 2)
