"""The wheel-synchronous template: what every revolution repeats, as a function of speed and wheel phase.

A window = synchronous part (centripetal level, gravity, contact-patch pulse; docs/physics.md §5)
+ road residual. The residual is what the image can predict; the synchronous part is fitted
here from the training windows and rendered at sampling: per speed bin, the mean revolution
(``bins`` phase bins, divided by ``speed_gain``) and its period in window samples, drawn at a
random wheel phase (no image shows it). numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

F32 = npt.NDArray[np.float32]
F64 = npt.NDArray[np.float64]
COARSE = 64  # phase bins of the per-window profile used to align phases


def period(windows: F32) -> F64:
    """[N, 3, L] -> [N] revolution period in samples, from the radial autocorrelation (refined at a far multiple)."""
    x = np.asarray(windows[:, 0], dtype=np.float64)
    x = x - x.mean(-1, keepdims=True)
    n = x.shape[-1]
    ac = np.fft.irfft(np.abs(np.fft.rfft(x, 2 * n, axis=-1)) ** 2, axis=-1)[:, :n]
    ac = ac / (n - np.arange(n))[None]  # unbiased: far lags are not penalised
    out = np.empty(len(x))
    for k, a in enumerate(ac):
        lo, hi = max(2, n // 64), n // 3
        seg = a[lo:hi]
        peak = np.flatnonzero((seg[1:-1] > seg[:-2]) & (seg[1:-1] >= seg[2:]) & (seg[1:-1] > 0.7 * seg.max()))
        p0 = lo + 1 + int(peak[0]) if len(peak) else lo + int(np.argmax(seg))  # first strong repeat
        m = max(1, int(0.7 * n // p0))  # refine at the m-th repeat: m times the precision
        c = m * p0
        half = max(2, p0 // 4)
        j = c - half + int(np.argmax(a[c - half : c + half + 1]))
        j = min(max(j, 1), n - 2)
        d = a[j - 1] - 2 * a[j] + a[j + 1]
        out[k] = (j + (0.5 * (a[j - 1] - a[j + 1]) / d if d < 0 else 0.0)) / m
    return out


def _fold(x: F32, phase: F64, bins: int) -> F64:
    """[3, L] samples at phases [L] in [0, 1) -> [3, bins] bin means (empty bins interpolated circularly)."""
    b = np.minimum((phase * bins).astype(np.int64), bins - 1)
    cnt = np.bincount(b, minlength=bins).astype(np.float64)
    prof = np.stack([np.bincount(b, weights=c, minlength=bins) for c in x]) / np.maximum(cnt, 1)
    full = cnt > 0
    if not full.all():
        grid = np.arange(bins)
        prof = np.stack([np.interp(grid, grid[full], p[full], period=bins) for p in prof])
    return np.asarray(prof)


def _shift(profile: F64, ref: F64) -> float:
    """Phase (in revolutions) to add to ``profile``'s phases so it lines up with ``ref`` (circular xcorr)."""
    n = profile.shape[-1]
    xc = np.fft.irfft((np.fft.rfft(ref, axis=-1) * np.conj(np.fft.rfft(profile, axis=-1))).sum(0), n)
    j = int(np.argmax(xc))
    a, b, c = xc[j - 1], xc[j], xc[(j + 1) % n]
    d = a - 2 * b + c
    return float(((j + (0.5 * (a - c) / d if d < 0 else 0.0)) / n) % 1.0)


def synchronous_average(windows: F32) -> F32:
    """[N, 3, L] -> the per-window wheel-synchronous average (each window folded at its own period)."""
    n = windows.shape[-1]
    out = np.empty_like(windows)
    for k, (w, p) in enumerate(zip(windows, period(windows), strict=True)):
        phase = (np.arange(n) / p) % 1.0
        prof = _fold(w, phase, COARSE)
        out[k] = np.stack([np.interp(phase * COARSE, np.arange(COARSE) + 0.5, q, period=COARSE) for q in prof])
    return out


def split_sync(raw: F32, road: F32 | None) -> tuple[F32, F32]:
    """(synchronous part, road residual) of windows [N, 3, L]: ``road`` (alignment's road.npy) if given."""
    sync = synchronous_average(raw) if road is None else raw - road
    return sync.astype(np.float32), (raw - sync).astype(np.float32)


def pick(n: int, limit: int = 2000) -> npt.NDArray[np.int64]:
    """At most ``limit`` evenly spaced positions of ``n``."""
    return np.linspace(0, n - 1, min(n, limit)).astype(np.int64)


@dataclass
class SyncTemplate:
    """Per speed bin: the mean revolution [3, bins] (/ speed_gain) and the period in samples."""

    speeds: F64  # [B] bin centres, m/s
    periods: F64  # [B] samples per revolution
    profiles: F64  # [B, 3, bins]

    @classmethod
    def fit(cls, sync: F32, speed: npt.ArrayLike, gain: F32, bin_mps: float = 0.5, bins: int = 256) -> SyncTemplate:
        """From synchronous parts [N, 3, L] at speeds [N] (gain [N] = speed_gain): phase-aligned bin means."""
        v, n = np.asarray(speed, dtype=np.float64), sync.shape[-1]
        x = sync / np.asarray(gain, dtype=np.float32)[:, None, None]
        per = period(sync)
        phases = [(np.arange(n) / p) % 1.0 for p in per]
        coarse = np.stack([_fold(w, ph, COARSE) for w, ph in zip(x, phases, strict=True)])
        ref = coarse[int(np.argmin(np.abs(v - np.median(v))))]
        for _ in range(2):  # align every window to the reference, then to the mean of the aligned ones
            shifts = [_shift(c, ref) for c in coarse]
            ref = np.mean([_fold(w, (ph + s) % 1.0, COARSE) for w, ph, s in zip(x, phases, shifts, strict=True)], 0)
        key = np.round(v / bin_mps).astype(np.int64)
        speeds, periods, profiles = [], [], []
        for b in np.unique(key):
            m = np.flatnonzero(key == b)
            ph = np.concatenate([(phases[i] + shifts[i]) % 1.0 for i in m])
            profiles.append(_fold(np.concatenate(list(x[m]), axis=1), ph, bins))
            speeds.append(float(v[m].mean()))
            periods.append(float(np.median(per[m])))
        return cls(np.asarray(speeds), np.asarray(periods), np.stack(profiles))

    @classmethod
    def fit_dataset(
        cls, tactile: F32, road: F32 | None, indices: npt.ArrayLike, speed: npt.ArrayLike, gain: F32
    ) -> SyncTemplate:
        """From (at most 2,000 evenly spaced) rows ``indices`` of a dataset's arrays (speed, gain: per index)."""
        idx = np.asarray(indices, dtype=np.int64)
        k = pick(len(idx))
        rows = np.sort(idx[k])
        at = np.argsort(idx[k])
        raw = np.asarray(tactile[rows], dtype=np.float32)
        sync, _ = split_sync(raw, None if road is None else np.asarray(road[rows], dtype=np.float32))
        v, g = np.asarray(speed, dtype=np.float64)[k][at], np.asarray(gain, dtype=np.float32)[k][at]
        return cls.fit(sync, v, g)

    def render(self, speed: npt.ArrayLike, gain: F32, length: int, rng: np.random.Generator) -> F32:
        """[N] speeds (gain [N]) -> [N, 3, length] m/s²: the nearest bin's revolution at a random wheel phase."""
        v = np.atleast_1d(np.asarray(speed, dtype=np.float64))
        bins = self.profiles.shape[-1]
        near = np.abs(v[:, None] - self.speeds[None]).argmin(1)
        per = np.interp(v, self.speeds, self.periods)
        out = np.empty((len(v), 3, length), np.float32)
        grid = np.arange(bins) + 0.5
        for k in range(len(v)):
            phase = (rng.uniform() + np.arange(length) / per[k]) % 1.0
            prof = self.profiles[near[k]]
            out[k] = np.stack([np.interp(phase * bins, grid, p, period=bins) for p in prof]) * float(gain[k])
        return out

    def state(self) -> dict[str, Any]:
        """Numbers only (checkpoint extra)."""
        return {"speeds": self.speeds.tolist(), "periods": self.periods.tolist(), "profiles": self.profiles.tolist()}

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> SyncTemplate:
        return cls(np.asarray(s["speeds"], float), np.asarray(s["periods"], float), np.asarray(s["profiles"], float))
