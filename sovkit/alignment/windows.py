"""Cut, for each keyframe, the tactile samples of the road the camera saw, on a distance grid.

For a keyframe at t0 with antenna position s0 = s(t0), the camera sees the road from
``d_near`` to ``d_far`` ahead of the reference point (default the camera). The wheel
crosses those points when the antenna is at s0 + (x_ref - x_wheel) + d, so

    t1 = s⁻¹(s0 + (x_ref - x_wheel) + d_near),  t2 = s⁻¹(s0 + (x_ref - x_wheel) + d_far)

and each tactile sample in [t1, t2] sits at road distance u = s(t) - s(t1) in [0, d_far - d_near].
The samples are resampled onto L uniform points in u. Where the samples are denser than
the grid (slow driving), the signal is first interpolated onto a grid q times finer,
low-passed with a symmetric (zero-phase) Hamming-windowed sinc FIR at the output Nyquist
(scipy.signal.firwin, 16q+1 taps, evaluated only at the kept points) and decimated by q,
so the distance-domain spectrum does not alias; where they are sparser, linear
interpolation is used directly (nothing above the grid's Nyquist).
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import numpy.typing as npt
from scipy import signal as sps

from sovkit.alignment.odometry import Odometry

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]

FILTER_MARGIN_M = 0.3  # road beyond each end of a window used by the anti-aliasing filter
REASONS = (
    "slow",  # speed below min_speed somewhere in [t0, t2]
    "not_forward",  # reversing or standing still inside the window
    "fix_quality",  # GNSS fix below the required quality
    "tactile_gap",  # tactile samples missing inside [t1, t2]
    "gnss_gap",  # no speed sample for too long inside [t0, t2]
    "past_end",  # the window ends after the log
    "label_change",  # road type or lighting changes inside the window
)


@dataclass(frozen=True)
class WindowParams:
    """Alignment parameters (stored in the dataset manifest)."""

    d_near: float = 0.6  # m ahead of the reference point
    d_far: float = 20.0
    length: int = 1024  # points per window
    min_speed: float = 1.0  # m/s
    fix: Literal["rtk-fixed", "rtk-float", "any"] = "rtk-fixed"  # least GNSS quality accepted
    max_tactile_gap_s: float = 0.02
    max_gnss_gap_s: float = 0.3
    keyframe_every_m: float = 2.0  # 0: every camera frame (the paper)
    reference: str = "camera"  # the visible range is measured from this: camera | antenna | wheel
    camera: str = ""  # camera name for the lever arm ('' = the only one)
    wheel: str = ""  # wheel name ('' = the only tactile topic's wheel)

    def __post_init__(self) -> None:
        if not 0 <= self.d_near < self.d_far:
            raise ValueError(f"d_near {self.d_near} / d_far {self.d_far}: need 0 <= d_near < d_far")
        if self.length < 16:
            raise ValueError(f"length {self.length}: need at least 16 points")
        if self.reference not in ("camera", "antenna", "wheel"):
            raise ValueError(f"reference {self.reference!r}: allowed camera, antenna, wheel")


@dataclass
class Window:
    """One accepted pair's tactile part."""

    t0_ns: int
    s0_m: float
    t1_ns: int
    t2_ns: int
    speed_mps: float  # mean over [t1, t2]
    samples: int  # tactile samples inside
    data: npt.NDArray[np.float32]  # [3, L]


@dataclass
class WindowResult:
    """Accepted windows and rejection counts by reason."""

    windows: list[Window] = field(default_factory=list)
    keyframes: list[int] = field(default_factory=list)  # index of the keyframe of each window
    rejected: Counter[str] = field(default_factory=Counter)


def select_keyframes(frame_t_ns: I64, odo: Odometry, every_m: float) -> npt.NDArray[np.intp]:
    """Indices of keyframes: every frame, or the first frame after each ``every_m`` of travel."""
    if every_m <= 0 or len(frame_t_ns) == 0:
        return np.arange(len(frame_t_ns))
    s = odo.at(frame_t_ns)
    picked = [0]
    last = s[0]
    for i in range(1, len(s)):
        if s[i] - last >= every_m:
            picked.append(i)
            last = s[i]
    return np.array(picked, dtype=np.intp)


def resample(u: F64, values: F64, length: int, span: float) -> F64:
    """Values [n, c] at increasing distances u -> [c, length] on a uniform grid over [0, span)."""
    step = span / length
    grid = np.arange(length) * step
    du = float(u[-1] - u[0]) / (len(u) - 1) if len(u) > 1 else step
    q = math.ceil(step / du) if du > 0 else 1
    if q <= 1:
        return np.stack([np.interp(grid, u, values[:, c]) for c in range(values.shape[1])])
    taps = _taps(q)
    half = len(taps) // 2
    fine = np.arange(-half, length * q + half) * (step / q)  # with the filter's margin at both ends
    out = np.empty((values.shape[1], length))
    lo, hi = fine < u[0], fine > u[-1]
    for c in range(values.shape[1]):
        v = values[:, c]
        x = np.interp(fine, u, v)
        # beyond the samples: odd extension (as filtfilt pads), so the ends keep their level and slope
        x[lo] = 2 * v[0] - np.interp(2 * u[0] - fine[lo], u, v)
        x[hi] = 2 * v[-1] - np.interp(2 * u[-1] - fine[hi], u, v)
        # zero-phase (symmetric) FIR evaluated only at the decimated points
        out[c] = np.lib.stride_tricks.sliding_window_view(x, len(taps))[::q] @ taps
    return out


@functools.cache
def _taps(q: int) -> F64:
    """Hamming-windowed sinc low-pass at 1/q of the fine grid's Nyquist, 16q+1 taps, unit DC gain."""
    taps: F64 = sps.firwin(16 * q + 1, 1.0 / q, window="hamming")
    return taps


def cut_windows(
    odo: Odometry,
    tactile_t_ns: I64,
    tactile: F64,
    frame_t_ns: I64,
    params: WindowParams,
    *,
    lever_m: float = 0.0,
    quality_t_ns: I64 | None = None,
    quality: npt.NDArray[np.integer] | None = None,
    labels_at: object = None,
) -> WindowResult:
    """Windows for every keyframe; ``lever_m`` = x_reference - x_wheel (vehicle frame, m).

    ``labels_at(t_ns_array) -> list of hashable labels`` marks a label change when the label
    at t0 differs from the label at any time up to t2.
    """
    res = WindowResult()
    span = params.d_far - params.d_near
    keys = select_keyframes(frame_t_ns, odo, params.keyframe_every_m)
    t_end = min(int(odo.t_ns[-1]), int(tactile_t_ns[-1])) if len(tactile_t_ns) else int(odo.t_ns[-1])
    gnss_dt = np.diff(odo.t_ns)
    accepted = np.zeros(256, dtype=bool)
    accepted[{"rtk-fixed": [4], "rtk-float": [4, 5], "any": list(range(1, 10))}[params.fix]] = True
    period = float(np.median(np.diff(tactile_t_ns))) if len(tactile_t_ns) > 1 else 0.0
    max_gap = max(params.max_tactile_gap_s * 1e9, 2.5 * period)
    for k in keys.tolist():
        t0 = int(frame_t_ns[k])
        s0 = float(odo.at(t0))
        a = s0 + lever_m + params.d_near
        t1 = odo.time_at(a, t0)
        t2 = None if t1 is None else odo.time_at(a + span, t1)
        if t1 is None or t2 is None or t2 > t_end or t0 < odo.t_ns[0]:
            res.rejected["past_end"] += 1
            continue
        i0 = int(np.searchsorted(odo.t_ns, t0, side="left"))
        i2 = int(np.searchsorted(odo.t_ns, t2, side="right"))
        v = odo.v_mps[max(i0 - 1, 0) : i2 + 1]
        if np.any(v <= 0.05):
            res.rejected["not_forward"] += 1
            continue
        if np.any(v < params.min_speed):
            res.rejected["slow"] += 1
            continue
        gaps = gnss_dt[max(i0 - 1, 0) : i2]
        if len(gaps) and gaps.max() > params.max_gnss_gap_s * 1e9:
            res.rejected["gnss_gap"] += 1
            continue
        if quality_t_ns is not None and quality is not None and len(quality_t_ns):
            qa = int(np.searchsorted(quality_t_ns, t0, side="right")) - 1
            qb = int(np.searchsorted(quality_t_ns, t2, side="right"))
            q = quality[max(qa, 0) : qb]
            if len(q) == 0 or not accepted[np.clip(q, 0, 255)].all():
                res.rejected["fix_quality"] += 1
                continue
        if labels_at is not None:
            ts = np.linspace(t0, t2, 16).astype(np.int64)
            labels = labels_at(ts)  # type: ignore[operator]
            if any(lab != labels[0] for lab in labels):
                res.rejected["label_change"] += 1
                continue
        j1 = int(np.searchsorted(tactile_t_ns, t1, side="left"))
        j2 = int(np.searchsorted(tactile_t_ns, t2, side="right"))
        ts = tactile_t_ns[max(j1 - 1, 0) : j2 + 1]
        if len(ts) < 4:
            res.rejected["tactile_gap"] += 1
            continue
        if np.diff(ts).max() > max_gap:
            res.rejected["tactile_gap"] += 1
            continue
        # samples a little beyond the window feed the anti-aliasing filter at its ends
        m1 = odo.time_at(a - FILTER_MARGIN_M, t0) or t1
        m2 = odo.time_at(a + span + FILTER_MARGIN_M, t1) or t2
        k1 = int(np.searchsorted(tactile_t_ns, min(m1, t1), side="left"))
        k2 = int(np.searchsorted(tactile_t_ns, max(m2, t2), side="right"))
        tk = tactile_t_ns[max(k1 - 1, 0) : k2 + 1]
        u = odo.at(tk) - a
        data = resample(u, tactile[max(k1 - 1, 0) : k2 + 1], params.length, span).astype(np.float32)
        inside = (ts >= t1) & (ts <= t2)
        res.windows.append(Window(t0, s0, t1, t2, span / ((t2 - t1) / 1e9), int(inside.sum()), data))
        res.keyframes.append(k)
    return res
