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
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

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
    odometry: Literal["rtk", "wheel", "fused"] = "fused"  # s(t): RTK speed, wheel turning, or both (wheel.py)
    max_bridge_s: float = 30.0  # wheel odometry spans GNSS outages / float stretches up to this long
    wheel_fit_m: float = 100.0  # the circumference is fitted to RTK over ± this distance
    channels: Literal["raw", "road", "both"] = "raw"  # road: minus the wheel-synchronous average (road.py)

    def __post_init__(self) -> None:
        if not 0 <= self.d_near < self.d_far:
            raise ValueError(f"d_near {self.d_near} / d_far {self.d_far}: need 0 <= d_near < d_far")
        if self.length < 16:
            raise ValueError(f"length {self.length}: need at least 16 points")
        if self.reference not in ("camera", "antenna", "wheel"):
            raise ValueError(f"reference {self.reference!r}: allowed camera, antenna, wheel")
        if self.channels not in ("raw", "road", "both"):
            raise ValueError(f"channels {self.channels!r}: allowed raw, road, both")
        if self.odometry not in ("rtk", "wheel", "fused"):
            raise ValueError(f"odometry {self.odometry!r}: allowed rtk, wheel, fused")
        if not 0 <= self.max_bridge_s <= 600 or not 10 <= self.wheel_fit_m <= 10_000:
            raise ValueError("max_bridge_s 0..600 s, wheel_fit_m 10..10000 m")


@dataclass
class Window:
    """One accepted pair's tactile part."""

    t0_ns: int
    s0_m: float
    t1_ns: int
    t2_ns: int
    speed_mps: float  # mean over [t1, t2]: the road ahead of the frame, never a model input
    samples: int  # tactile samples inside
    data: npt.NDArray[np.float32]  # [3, L]
    odometry: str = "rtk"  # what gave s(t) here: rtk, fused, or wheel (bridging a GNSS outage)


@dataclass
class WindowResult:
    """Accepted windows and rejection counts by reason."""

    windows: list[Window] = field(default_factory=list)
    keyframes: list[int] = field(default_factory=list)  # index of the keyframe of each window
    rejected: Counter[str] = field(default_factory=Counter)
    reasons: dict[int, str] = field(default_factory=dict)  # keyframe index -> why it was rejected
    data: npt.NDArray[np.float32] | None = None  # [n, c, L]: every window's data (theirs are views of it)


def lever_arm_of(g: dict[str, Any], wheel: str, camera: str, reference: str) -> float:
    """x_reference - x_wheel from a rig's ``geometry`` (as a dict; 0 for unknown positions)."""
    x_wheel = float(g.get("wheels", {}).get(wheel, {}).get("x", 0.0))
    if reference == "camera":
        x_ref = float(g.get("cameras", {}).get(camera, {}).get("x", 0.0))
    elif reference == "antenna":
        x_ref = float(g.get("gnss_antenna", {}).get("x", 0.0))
    else:
        x_ref = x_wheel
    return x_ref - x_wheel


class KeyframePicker:
    """The first frame, then the first frame after each ``every_m`` of travel (0: every frame).

    Stateful, so frames can come in pieces (a live stream) and pick exactly what one call
    over all of them picks.
    """

    def __init__(self, every_m: float) -> None:
        self.every_m = every_m
        self.last: float | None = None

    def pick(self, s: F64) -> npt.NDArray[np.bool_]:
        """Which of the next frames (at antenna distances ``s``) are keyframes."""
        out = np.zeros(len(s), dtype=bool)
        for i, si in enumerate(s.tolist()):
            if self.every_m <= 0 or self.last is None or si - self.last >= self.every_m:
                out[i] = True
                self.last = si
        return out


def select_keyframes(frame_t_ns: I64, odo: Odometry, every_m: float) -> npt.NDArray[np.intp]:
    """Indices of keyframes: every frame, or the first frame after each ``every_m`` of travel."""
    if every_m <= 0 or len(frame_t_ns) == 0:
        return np.arange(len(frame_t_ns))
    return np.flatnonzero(KeyframePicker(every_m).pick(odo.at(frame_t_ns))).astype(np.intp)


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


def resample_many(
    u: F64,
    values: F64,
    bounds: npt.NDArray[np.intp],
    length: int,
    span: float,
    *,
    rows: npt.NDArray[np.intp] | None = None,
) -> F64:
    """:func:`resample` of many windows at once: window w is ``u[bounds[w]:bounds[w + 1]]`` -> [W, c, length].

    Sample i's values are ``values[i]``, or ``values[rows[i]]`` (so a caller need not gather them).
    Windows that need the same oversampling q share one fine grid, so each group costs a few
    array operations: one ``np.interp`` per channel over the group's windows (each window's
    distances shifted by its own offset, so the concatenation increases and no window reads
    another's samples: queries are clipped to the window first, which is what ``np.interp``'s
    clamping does) and one FIR product. Equal to :func:`resample` per window up to float64
    rounding (the shift and the order of the FIR sums; ~1e-12 relative, far below float32).
    """
    n_w, n_c = len(bounds) - 1, values.shape[1]
    out = np.empty((n_w, n_c, length))
    if n_w == 0:
        return out
    step = span / length
    first, last = bounds[:-1], bounds[1:] - 1
    u0, u1 = u[first], u[last]
    count = last - first
    du = np.where(count > 0, (u1 - u0) / np.maximum(count, 1), step)
    q = np.ones(n_w, dtype=np.int64)
    pos = du > 0
    q[pos] = np.ceil(step / du[pos]).astype(np.int64)  # as math.ceil in resample
    q = np.maximum(q, 1)
    width = float(np.max(u1 - u0)) + 1.0  # each window's distances, shifted to its own stretch
    shift = np.arange(n_w) * width - u0  # window w's samples start at w * width
    sizes = np.diff(bounds)
    ends_at = (first, last) if rows is None else (rows[first], rows[last])
    for qq in np.unique(q).tolist():
        sel = np.flatnonzero(q == qq)
        take = _ranges(first[sel], sizes[sel])  # the group's samples only: np.interp's slopes cover no others
        us = np.take(u, take) + np.repeat(shift[sel], sizes[sel])
        src = take if rows is None else np.take(rows, take)
        vals = np.empty((n_c, len(src)))  # each channel contiguous (np.take: far faster than fancy indexing)
        for c in range(n_c):
            np.take(values[:, c], src, out=vals[c], mode="clip")  # "raise" would buffer the output
        if qq <= 1:
            fine = np.arange(length) * step
        else:
            half = len(_taps(qq)) // 2
            fine = np.arange(-half, length * qq + half) * (step / qq)
        a, b = u0[sel], u1[sel]
        query = fine[None, :] + shift[sel, None]  # inside the window's samples: clipping changes nothing
        ends = np.flatnonzero((fine[0] < a) | (fine[-1] > b))  # rare: the samples usually reach past the grid
        lo, hi = fine[None, :] < a[ends, None], fine[None, :] > b[ends, None]
        if len(ends):
            ae, be = a[ends, None], b[ends, None]
            qe = fine[None, :] if qq <= 1 else np.where(lo, 2 * ae - fine, np.where(hi, 2 * be - fine, fine))
            query[ends] = np.clip(qe, ae, be) + shift[sel[ends], None]
        x = np.empty((n_c, len(sel), len(fine)))
        for c in range(n_c):
            x[c] = np.interp(query, us, vals[c])
        if qq <= 1:
            out[sel] = x.transpose(1, 0, 2)
            continue
        if len(ends):  # beyond the samples: odd extension (as filtfilt pads), so the ends keep their level and slope
            v0 = values[ends_at[0][sel[ends]]].T[:, :, None]
            v1 = values[ends_at[1][sel[ends]]].T[:, :, None]
            xe = x[:, ends]
            x[:, ends] = np.where(lo[None], 2 * v0 - xe, np.where(hi[None], 2 * v1 - xe, xe))
        out[sel] = _fir_decimate(x, qq, length).transpose(1, 0, 2)
    return out


def _ranges(starts: npt.NDArray[np.intp], sizes: npt.NDArray[np.intp]) -> npt.NDArray[np.intp]:
    """The indices ``start .. start + size - 1`` of every (start, size), concatenated."""
    ends = np.cumsum(sizes)
    total = int(ends[-1]) if len(ends) else 0
    out: npt.NDArray[np.intp] = np.arange(total, dtype=np.intp) + np.repeat(starts - (ends - sizes), sizes)
    return out


FIR_BLOCK = 32  # outputs per block of the FIR's matrix product
BLAS_ONE_THREAD = 1 << 18  # OpenBLAS multiplies m n k up to this on one thread (beyond: all cores, spinning)


def _fir_decimate(x: F64, q: int, length: int) -> F64:
    """Zero-phase FIR (:func:`_taps`, 16q+1 taps) of x [..., (length + 16) q] at every q-th point -> [..., length].

    Output k is ``taps @ x[..., k q : k q + 16 q + 1]`` (centred on fine point k q + 8 q; the
    taps are symmetric, so this is the convolution). Outputs go ``FIR_BLOCK`` at a time: the
    fine points a block reads, (B + 16) q of them, times a banded [(B + 16) q, B] matrix of
    the taps (BLAS: ~3x the multiplications of a direct FIR, yet ~2x faster than
    ``scipy.signal.upfirdn``'s scalar loop). Equal to the direct sums up to float64 rounding
    (their order: < 1e-15 of the peak on the bench drive, whose float32 windows are unchanged).
    """
    b = FIR_BLOCK
    blocks = -(-length // b)
    need = (blocks * b + 16) * q
    if x.shape[-1] < need:  # a length that is no multiple of the block: zeros read only by dropped outputs
        x = np.concatenate([x, np.zeros((*x.shape[:-1], need - x.shape[-1]))], axis=-1)
    x = np.ascontiguousarray(x)
    k = (b + 16) * q
    view = np.lib.stride_tricks.as_strided(
        x, shape=(*x.shape[:-1], blocks, k), strides=(*x.strides[:-1], b * q * x.itemsize, x.itemsize)
    )
    # one BLAS product per stack of `per` blocks of one signal: on one core (CPU time, not wall, is the
    # cost), and a signal's outputs do not depend on the others in the batch (the rows each product holds)
    per = max((d for d in range(1, blocks + 1) if blocks % d == 0 and d * k * b <= BLAS_ONE_THREAD), default=1)
    y = np.matmul(np.ascontiguousarray(view).reshape(-1, per, k), _fir_matrix(q, b))
    out: F64 = y.reshape(*x.shape[:-1], blocks * b)[..., :length]
    return out


@functools.cache
def _fir_matrix(q: int, b: int) -> F64:
    """[(b + 16) q, b]: column k holds the taps at rows k q .. k q + 16 q."""
    taps = _taps(q)
    m = np.zeros(((b + 16) * q, b))
    for k in range(b):
        m[k * q : k * q + len(taps), k] = taps
    m.flags.writeable = False
    return m


@functools.cache
def _taps(q: int) -> F64:
    """Hamming-windowed sinc low-pass at 1/q of the fine grid's Nyquist, 16q+1 taps, unit DC gain."""
    from scipy import signal as sps

    taps: F64 = sps.firwin(16 * q + 1, 1.0 / q, window="hamming")
    return taps


class _RangeQuery:
    """min or max of ``values[lo:hi]`` for many (lo, hi) at once (sparse table, O(1) per query)."""

    def __init__(self, values: npt.NDArray[np.floating | np.integer], op: np.ufunc) -> None:
        self.op = op
        self.levels = [values]
        width = 1
        while 2 * width <= len(values):
            prev = self.levels[-1]
            self.levels.append(op(prev[:-width], prev[width:]))
            width *= 2

    def __call__(self, lo: npt.NDArray[np.intp], hi: npt.NDArray[np.intp]) -> npt.NDArray[np.float64]:
        """Queries with hi > lo."""
        out = np.empty(len(lo))
        k = np.floor(np.log2(np.maximum(hi - lo, 1))).astype(np.intp)
        for level in np.unique(k).tolist():
            sel = k == level
            table = self.levels[level]
            out[sel] = self.op(table[lo[sel]], table[hi[sel] - (1 << level)])
        return out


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
    keys: npt.NDArray[np.intp] | None = None,
    gnss_t_ns: I64 | None = None,
    bridged: list[tuple[int, int]] | None = None,
    label: str = "rtk",
) -> WindowResult:
    """Windows for every keyframe; ``lever_m`` = x_reference - x_wheel (vehicle frame, m).

    ``labels_at(t_ns_array) -> list of hashable labels`` marks a label change when the label
    at t0 differs from the label at any of 16 times up to t2. The checks run for all
    keyframes at once, and the accepted windows are resampled in batches (:func:`resample_many`). ``keys`` (indices
    into ``frame_t_ns``) restricts the work to those keyframes (a chunk of
    :func:`select_keyframes`), so a long log is cut in pieces of bounded memory (:class:`WindowCutter`
    cuts the pieces of one log without redoing its log-wide part). ``gnss_t_ns``
    are the speed epochs (default: the odometry's samples) for the gap check; GNSS gaps and
    unaccepted fixes inside ``bridged`` intervals (spanned by wheel odometry) are forgiven and
    such windows are marked ``odometry: wheel``; the others get ``label``.
    """
    cutter = WindowCutter(
        odo,
        tactile_t_ns,
        tactile,
        frame_t_ns,
        params,
        lever_m=lever_m,
        quality_t_ns=quality_t_ns,
        quality=quality,
        labels_at=labels_at,
        gnss_t_ns=gnss_t_ns,
        bridged=bridged,
        label=label,
    )
    return cutter.cut(keys)


class WindowCutter:
    """:func:`cut_windows` of one log, keyframes chunk by chunk: what depends only on the log is computed once.

    ``cut(keys)`` gives exactly what ``cut_windows(..., keys=keys)`` gives.
    """

    def __init__(
        self,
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
        gnss_t_ns: I64 | None = None,
        bridged: list[tuple[int, int]] | None = None,
        label: str = "rtk",
    ) -> None:
        self.odo, self.tactile_t_ns, self.tactile, self.frame_t_ns = odo, tactile_t_ns, tactile, frame_t_ns
        self.params, self.lever_m, self.labels_at, self.label = params, lever_m, labels_at, label
        self.quality_t_ns, self.quality = quality_t_ns, quality
        self.g_t = odo.t_ns if gnss_t_ns is None else gnss_t_ns
        self.spans = sorted(bridged or [])

    @functools.cached_property
    def _v_min(self) -> _RangeQuery:
        return _RangeQuery(self.odo.v_mps, np.minimum)

    @functools.cached_property
    def _gnss_gaps(self) -> tuple[F64, _RangeQuery]:
        """Gaps between speed epochs (0 where the wheel spans them) and their range maximum."""
        gnss_dt = np.diff(self.g_t).astype(np.float64)
        if self.spans and len(gnss_dt):
            gnss_dt[_within(self.g_t[:-1], self.g_t[1:], self.spans)] = 0.0  # gaps the wheel spans
        return gnss_dt, _RangeQuery(gnss_dt, np.maximum)

    @functools.cached_property
    def _bad_fixes(self) -> I64:
        """Running count of unaccepted fixes (0 first) over ``quality_t_ns``."""
        assert self.quality_t_ns is not None and self.quality is not None
        accepted = np.zeros(256, dtype=bool)
        accepted[{"rtk-fixed": [4], "rtk-float": [4, 5], "any": list(range(1, 10))}[self.params.fix]] = True
        unaccepted = ~accepted[np.clip(self.quality, 0, 255)]
        if self.spans:
            nxt = np.append(self.quality_t_ns[1:], self.quality_t_ns[-1])
            unaccepted &= ~_within(self.quality_t_ns, nxt, self.spans)
        return np.concatenate(([0], np.cumsum(unaccepted)))

    @functools.cached_property
    def _tactile_gaps(self) -> npt.NDArray[np.intp]:
        """Samples g followed by a gap (to g + 1) longer than the accepted one."""
        dt = np.diff(self.tactile_t_ns)
        period = float(np.median(dt))
        max_gap = max(self.params.max_tactile_gap_s * 1e9, 2.5 * period)
        return np.flatnonzero(dt > max_gap)

    @functools.cached_property
    def _columns(self) -> F64:
        """The tactile samples column by column (each channel contiguous, for fast gathers)."""
        return np.asfortranarray(self.tactile)

    def cut(self, keys: npt.NDArray[np.intp] | None = None) -> WindowResult:
        """Windows of the keyframes ``keys`` (default: :func:`select_keyframes` of the whole log)."""
        odo, tactile_t_ns, params = self.odo, self.tactile_t_ns, self.params
        res = WindowResult()
        span = params.d_far - params.d_near
        if keys is None:
            keys = select_keyframes(self.frame_t_ns, odo, params.keyframe_every_m)
        n_odo = len(odo.t_ns)
        if len(keys) == 0 or n_odo < 2 or len(tactile_t_ns) < 2:
            res.rejected["past_end"] += len(keys)
            res.reasons = dict.fromkeys(keys.tolist(), "past_end")
            return res
        t_end = min(int(odo.t_ns[-1]), int(tactile_t_ns[-1]))
        t0 = self.frame_t_ns[keys].astype(np.int64)
        s0 = odo.at(t0)
        a = s0 + self.lever_m + params.d_near
        t1 = odo.times_at(a, t0)
        t2 = odo.times_at(a + span, np.where(t1 >= 0, t1, t0))
        why_not = ("", *REASONS)
        reason = np.zeros(len(keys), dtype=np.int8)  # 0: accepted so far, else 1 + index in REASONS
        reason[(t1 < 0) | (t2 < 0) | (t2 > t_end) | (t0 < odo.t_ns[0])] = why_not.index("past_end")

        def reject(mask: npt.NDArray[np.bool_], why: str) -> None:
            reason[(reason == 0) & mask] = why_not.index(why)

        alive = reason == 0
        i0 = np.searchsorted(odo.t_ns, t0, side="left")
        i2 = np.searchsorted(odo.t_ns, np.where(alive, t2, t0), side="right")
        lo = np.maximum(i0 - 1, 0)
        hi = np.minimum(i2 + 1, n_odo)
        vmin = self._v_min(lo, np.maximum(hi, lo + 1))
        reject(vmin <= 0.05, "not_forward")
        reject(vmin < params.min_speed, "slow")
        g_t = self.g_t
        g_lo = np.maximum(np.searchsorted(g_t, t0, side="left") - 1, 0)
        g_hi = np.minimum(np.searchsorted(g_t, np.where(alive, t2, t0), side="right"), len(g_t) - 1)
        has_gaps = g_hi > g_lo
        gmax = np.zeros(len(keys))
        if has_gaps.any():
            gmax[has_gaps] = self._gnss_gaps[1](g_lo[has_gaps], g_hi[has_gaps])
        reject(gmax > params.max_gnss_gap_s * 1e9, "gnss_gap")
        quality_t_ns = self.quality_t_ns
        if quality_t_ns is not None and self.quality is not None and len(quality_t_ns):
            bad = self._bad_fixes
            qa = np.maximum(np.searchsorted(quality_t_ns, t0, side="right") - 1, 0)
            qb = np.searchsorted(quality_t_ns, t2, side="right")
            reject((qb <= qa) | (bad[np.maximum(qb, qa)] - bad[qa] > 0), "fix_quality")
        if self.labels_at is not None:
            reject(self._label_changes(t0, t2, reason == 0), "label_change")
        j1 = np.searchsorted(tactile_t_ns, t1, side="left")
        j2 = np.searchsorted(tactile_t_ns, t2, side="right")
        tlo = np.maximum(j1 - 1, 0)
        thi = np.minimum(j2 + 1, len(tactile_t_ns))
        gap_at = self._tactile_gaps  # gap between sample g and g + 1
        gaps_inside = np.searchsorted(gap_at, thi - 1, side="left") - np.searchsorted(gap_at, tlo, side="left")
        reject((thi - tlo < 4) | (gaps_inside > 0), "tactile_gap")
        for i, k in zip(np.flatnonzero(reason).tolist(), keys[reason != 0].tolist(), strict=True):
            res.rejected[why_not[reason[i]]] += 1
            res.reasons[int(k)] = why_not[reason[i]]
        ok = np.flatnonzero(reason == 0)
        if not len(ok):
            return res
        data = res.data = self._resample(a[ok], t0[ok], t1[ok], t2[ok])
        t0s, s0s, t1s, t2s = t0[ok].tolist(), s0[ok].tolist(), t1[ok].tolist(), t2[ok].tolist()
        samples = (j2[ok] - j1[ok]).tolist()
        spans = self.spans
        for n, i in enumerate(ok.tolist()):
            w1, w2 = t1s[n], t2s[n]
            how = "wheel" if spans and _overlaps(t0s[n], w2, spans) else self.label
            res.windows.append(Window(t0s[n], s0s[n], w1, w2, span / ((w2 - w1) / 1e9), samples[n], data[n], how))
            res.keyframes.append(int(keys[i]))
        return res

    def _label_changes(self, t0: I64, t2: I64, live_mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """Whether the label at t0 differs from the label at any of 16 times up to t2 (only where ``live_mask``)."""
        changed = np.zeros(len(t0), dtype=bool)
        live = np.flatnonzero(live_mask)
        if len(live):
            ts = np.linspace(t0[live], t2[live], 16, axis=1).astype(np.int64)  # [n, 16]
            labels = self.labels_at(ts.ravel())  # type: ignore[operator]
            codes: dict[Any, int] = {}
            ids = np.array([codes.setdefault(lab, len(codes)) for lab in labels], dtype=np.int64).reshape(-1, 16)
            changed[live] = (ids[:, 1:] != ids[:, :1]).any(axis=1)
        return changed

    def _resample(self, a: F64, t0: I64, t1: I64, t2: I64) -> npt.NDArray[np.float32]:
        """The accepted windows (road ahead from distance ``a``) on the distance grid, [n, c, L] float32."""
        odo, tactile_t_ns, span = self.odo, self.tactile_t_ns, self.params.d_far - self.params.d_near
        # samples a little beyond the window feed the anti-aliasing filter at its ends
        m1 = odo.times_at(a - FILTER_MARGIN_M, t0)
        m2 = odo.times_at(a + span + FILTER_MARGIN_M, t1)
        m1 = np.where(m1 >= 0, np.minimum(m1, t1), t1)
        m2 = np.where(m2 >= 0, np.maximum(m2, t2), t2)
        k1 = np.maximum(np.searchsorted(tactile_t_ns, m1, side="left") - 1, 0)
        k2 = np.minimum(np.searchsorted(tactile_t_ns, m2, side="right") + 1, len(tactile_t_ns))
        # every window's samples at once: their indices, road distances and the resampling in batches
        sizes = k2 - k1
        bounds = np.concatenate(([0], np.cumsum(sizes))).astype(np.intp)
        take = _ranges(k1, sizes)
        first = int(k1.min())
        s_tac = odo.at(tactile_t_ns[first : int(k2.max())])  # s once per sample, however many windows hold it
        dist = np.take(s_tac, take - first) - np.repeat(a, sizes)
        out: npt.NDArray[np.float32] = resample_many(
            dist, self._columns, bounds, self.params.length, span, rows=take
        ).astype(np.float32)
        return out


def _within(a: I64, b: I64, spans: list[tuple[int, int]]) -> npt.NDArray[np.bool_]:
    """[a, b] lies inside one of the sorted ``spans``."""
    starts = np.array([x for x, _ in spans], dtype=np.int64)
    ends = np.array([y for _, y in spans], dtype=np.int64)
    i = np.searchsorted(starts, a, side="right") - 1
    return (i >= 0) & (b <= ends[np.maximum(i, 0)])


def _overlaps(a: int, b: int, spans: list[tuple[int, int]]) -> bool:
    return any(x < b and a < y for x, y in spans)
