"""Wheel odometry from the in-tire accelerometer, and s(t) fused with RTK.

The sensor on the inner liner passes the contact patch once per revolution; there the
tangential axis shows a bipolar pulse (entry, exit) whose zero crossing is the patch centre.

1. **Pulses.** The tangential signal minus its moving mean over ~1/6 revolution (the window
   follows the RTK speed, so gravity, which turns once per revolution, is removed while the
   short pulse stays); a lead peak above 35 % of the local maximum, the next opposite peak,
   and the zero crossing between them, interpolated between samples. The pulse's sign is
   found per log.
2. **Revolutions.** Consecutive pulses n = round(Δt / local median interval) revolutions apart
   (n ≤ 3, within 0.2 of an integer; anything else starts a new segment). No RTK is needed to
   count, so outages are spanned.
3. **Circumference.** In every stretch of good RTK (accepted fix, no speed gap), the RTK
   distance at the pulses against the revolution count, fitted by a sliding straight line over
   ±``wheel_fit_m``: the distance per revolution C (it follows speed, load and slip over that
   scale). Inside an outage C is interpolated from both sides.
4. **Fused s(t)** on a 10 ms grid: inside a wheel segment, a monotone cubic (PCHIP) through
   (pulse time, Σ C); between segments (stops, lost pulses) the RTK distance, continued
   without a jump. ``wheel``: one circumference for the whole log (the pure wheel odometer).
5. **Quality check** per log: too few pulses for the revolutions RTK implies (a sensor not in
   the tire, a dead one), a saturated tangential axis, or an inconsistent circumference fall
   back to RTK, and the reason is stored with the log.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt
from scipy.interpolate import PchipInterpolator
from scipy.ndimage import maximum_filter1d, uniform_filter1d
from scipy.signal import savgol_filter

from sovkit.alignment.odometry import Odometry

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
C_GUESS = 1.9  # m per revolution, only for the filter window (tires of R 0.25..0.4 m)
GRID_NS = 10_000_000
MIN_COVERAGE = 0.8  # fraction of the revolutions RTK implies (moving >= 2 m/s) that must be seen
MAX_CLIPPED = 0.01  # fraction of tangential samples at full scale
HARD_ACCEL = 0.5  # m/s²: above this (with good RTK) slip varies too fast for the wheel's scale


@dataclass
class WheelResult:
    """Fused (or wheel-only) s(t), where RTK was bridged, and what the check found."""

    odo: Odometry | None  # None: fall back to RTK
    bridged: list[tuple[int, int]] = field(default_factory=list)  # (start, end) ns of bridged RTK trouble
    info: dict[str, Any] = field(default_factory=dict)
    pulses: F64 = field(default_factory=lambda: np.zeros(0))  # patch centre times (ns), smoothed
    count: I64 = field(default_factory=lambda: np.zeros(0, np.int64))  # revolution of each pulse
    seg: I64 = field(default_factory=lambda: np.zeros(0, np.int64))  # counting segment of each pulse


def speed_hint(t_ns: I64, radial: F64, rtk: Odometry) -> F64:
    """Speed from the centripetal level (v ∝ √(mean radial)), scaled to RTK where the car moves.

    Only sets filter windows, so it needs no RTK inside outages (where RTK may say 0).
    """
    period = float(np.median(np.diff(t_ns))) / 1e9
    level = np.sqrt(np.clip(uniform_filter1d(radial, max(int(1.0 / period), 3), mode="nearest"), 0.0, None))
    v_rtk = np.abs(rtk.speed_at(t_ns))
    sel = (v_rtk > 2.0) & (level > 0)
    k = float(np.median(v_rtk[sel] / level[sel])) if sel.sum() > 100 else 0.0
    return np.asarray(np.clip(k * level, 0.8, 60.0), dtype=np.float64)


def _highpass(x: F64, t_ns: I64, v: F64) -> F64:
    """x minus its moving mean over ~1/6 revolution at speed v (removes the turning gravity)."""
    period = float(np.median(np.diff(t_ns))) / 1e9
    w = np.clip(np.round(C_GUESS / v / period / 6.0), 3, 301).astype(np.int64)
    bands = np.unique(np.round(np.geomspace(3, 301, 40)).astype(np.int64))
    idx = np.clip(np.searchsorted(bands, w), 0, len(bands) - 1).astype(np.uint8)
    x = np.ascontiguousarray(x)
    out = np.empty_like(x)
    order = np.argsort(idx, kind="stable")  # the samples of each band, in time order
    cut = np.searchsorted(idx[order], np.arange(len(bands) + 1)).tolist()
    for i in range(len(bands)):
        at = order[cut[i] : cut[i + 1]]
        if len(at):
            size = int(bands[i])
            # the filter is a running sum from the first sample: a prefix reaching size past the last use is exact
            mean = uniform_filter1d(x[: int(at[-1]) + size + 1], size, mode="nearest")
            out[at] = x[at] - mean[at]
    return out


def _pairs(y: F64, thr: F64) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
    """Each positive peak (above ``thr``: 35 % of the local maximum) and the first negative one after it."""
    mid = y[1:-1]
    lead = np.flatnonzero((mid > thr[1:-1]) & (mid >= y[:-2]) & (mid > y[2:])) + 1
    trail = np.flatnonzero((-mid > thr[1:-1]) & (mid <= y[:-2]) & (mid < y[2:])) + 1
    if len(lead) < 4 or len(trail) < 4:
        return np.zeros(0, np.intp), np.zeros(0, np.intp)
    q = np.searchsorted(trail, lead, side="right")
    ok = q < len(trail)
    tr = trail[np.minimum(q, len(trail) - 1)]
    ok &= tr < np.append(lead[1:], len(y))
    return lead[ok], tr[ok]


def patch_times(t_ns: I64, tactile: F64, rtk: Odometry) -> F64:
    """Times (ns, float) of the contact patch centre, one per detected revolution."""
    if len(t_ns) < 100:
        return np.zeros(0)
    x = _highpass(tactile[:, 1], t_ns, speed_hint(t_ns, tactile[:, 0], rtk))
    span = max(round(2e9 / float(np.median(np.diff(t_ns)))), 8)
    thr = 0.35 * maximum_filter1d(np.abs(x), span, mode="nearest")  # |y| is |x| for either polarity
    best: tuple[float, F64, npt.NDArray[np.intp], npt.NDArray[np.intp]] | None = None
    for sign in (1.0, -1.0):  # polarity: entry then exit within the patch is the short lead -> trail gap
        y = sign * x
        lead, trail = _pairs(y, thr)
        if len(lead) and (best is None or float(np.median(trail - lead)) < best[0]):
            best = (float(np.median(trail - lead)), y, lead, trail)
    return _crossings(t_ns, best[1], best[2], best[3]) if best is not None else np.zeros(0)


def _peak_time(t_ns: I64, y: F64, i: npt.NDArray[np.intp]) -> F64:
    """Sub-sample time of the peaks of y at samples i (parabola through three samples)."""
    i = np.clip(i, 1, len(y) - 2)
    a, b, c = y[i - 1], y[i], y[i + 1]
    den = a - 2 * b + c
    with np.errstate(divide="ignore", invalid="ignore"):
        off = np.where(den != 0, 0.5 * (a - c) / den, 0.0)
    off = np.clip(off, -0.5, 0.5)
    step = np.where(off >= 0, t_ns[i + 1] - t_ns[i], t_ns[i] - t_ns[i - 1]).astype(np.float64)
    return np.asarray(t_ns[i] + off * step, dtype=np.float64)


def _crossings(t_ns: I64, y: F64, lead: npt.NDArray[np.intp], trail: npt.NDArray[np.intp]) -> F64:
    """Patch centre: midway between the entry and the exit peak (each to a fraction of a sample)."""
    return 0.5 * (_peak_time(t_ns, y, lead) + _peak_time(t_ns, -y, trail))


def revolutions(times: F64) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """Revolution count of every pulse and its segment number (a new one where counting broke)."""
    if len(times) < 2:
        return np.zeros(len(times), np.int64), np.zeros(len(times), np.int64)
    dt = np.diff(times)
    pad = np.pad(dt, 5, mode="edge")
    local = np.median(np.lib.stride_tricks.sliding_window_view(pad, 11), axis=1)
    ratio = dt / local
    n = np.round(ratio)
    good = (n >= 1) & (n <= 3) & (np.abs(ratio - n) < 0.2)
    seg = np.concatenate(([0], np.cumsum(~good)))
    count = np.concatenate(([0], np.cumsum(np.where(good, n, 0))))
    return count.astype(np.int64), seg.astype(np.int64)


def _rtk_bad(
    gnss_t: I64, quality_t: I64 | None, quality_ok: npt.NDArray[np.bool_] | None, max_gap_ns: float
) -> list[tuple[int, int]]:
    """Intervals where RTK distance cannot be trusted: speed gaps and unaccepted fixes."""
    bad = []
    gaps = np.flatnonzero(np.diff(gnss_t) > max_gap_ns)
    bad += [(int(gnss_t[i]), int(gnss_t[i + 1])) for i in gaps.tolist()]
    if quality_t is not None and quality_ok is not None and len(quality_t):
        d = np.diff(np.concatenate(([0], (~quality_ok).astype(np.int8), [0])))
        ends = np.append(quality_t, max(int(gnss_t[-1]) if len(gnss_t) else 0, int(quality_t[-1])))
        for a, b in zip(np.flatnonzero(d == 1).tolist(), np.flatnonzero(d == -1).tolist(), strict=True):
            bad.append((int(quality_t[a]), int(ends[b])))
    bad.sort()
    merged: list[tuple[int, int]] = []
    for a, b in bad:
        if merged and a <= merged[-1][1]:
            merged[-1] = (merged[-1][0], max(merged[-1][1], b))
        else:
            merged.append((a, b))
    return merged


def _inside(t: F64, intervals: list[tuple[int, int]]) -> npt.NDArray[np.bool_]:
    if not intervals:
        return np.zeros(len(t), dtype=bool)
    starts = np.array([a for a, _ in intervals], dtype=np.float64)
    ends = np.array([b for _, b in intervals], dtype=np.float64)
    i = np.searchsorted(starts, t, side="right") - 1
    return (i >= 0) & (t <= ends[np.maximum(i, 0)])


def _circumference(  # noqa: PLR0917
    times: F64, count: F64, seg: I64, rtk: Odometry, good: npt.NDArray[np.bool_], fit_revs: int
) -> F64:
    """Distance per revolution at every pulse: sliding line fit of RTK distance on the count."""
    c = np.full(len(times), np.nan)
    s = rtk.at(times)
    # stretches: same wheel segment, good RTK, consecutive pulses
    key = np.where(good, seg, -1)
    brk = np.flatnonzero(np.diff(key) != 0) + 1
    for a, b in zip(np.concatenate(([0], brk)).tolist(), np.concatenate((brk, [len(times)])).tolist(), strict=True):
        if key[a] < 0 or b - a < 10:
            continue
        k = count[a:b].astype(np.float64)
        y = s[a:b]
        cs = [np.concatenate(([0.0], np.cumsum(v))) for v in (np.ones_like(k), k, y, k * k, k * y)]
        lo = np.clip(np.searchsorted(k, k - fit_revs, side="left"), 0, b - a)
        hi = np.clip(np.searchsorted(k, k + fit_revs, side="right"), 0, b - a)
        n, sk, sy, skk, sky = (v[hi] - v[lo] for v in cs)
        den = n * skk - sk * sk
        with np.errstate(divide="ignore", invalid="ignore"):
            c[a:b] = np.where((n >= 8) & (den > 0), (n * sky - sk * sy) / den, np.nan)
    return c


def smooth_times(times: F64, count: I64, seg: I64, revs: int = 11) -> F64:
    """Pulse times smoothed by a local cubic over ``revs`` revolutions (Savitzky-Golay, per segment).

    A pulse is timed to ~0.1 ms (a few mm of road at speed); the wheel's rate changes slowly.
    """
    out = times.copy()
    brk = np.flatnonzero(np.diff(seg) != 0) + 1
    for a, b in zip(np.concatenate(([0], brk)).tolist(), np.concatenate((brk, [len(times)])).tolist(), strict=True):
        grid = np.arange(count[a], count[b - 1] + 1)
        if len(grid) < revs + 2:
            continue
        t_grid = np.interp(grid, count[a:b], times[a:b] - times[a])
        smooth = savgol_filter(t_grid, revs, 3, mode="interp")
        out[a:b] = np.interp(count[a:b], grid, smooth) + times[a]
    return out


def _accel(times: F64, count: I64, seg: I64, c: float) -> F64:
    """Longitudinal acceleration at every pulse from the wheel's rate (smoothed over ~5 revolutions)."""
    acc = np.zeros(len(times))
    brk = np.flatnonzero(np.diff(seg) != 0) + 1
    for a, b in zip(np.concatenate(([0], brk)).tolist(), np.concatenate((brk, [len(times)])).tolist(), strict=True):
        if b - a < 6:
            continue
        t = times[a:b] / 1e9
        mid = 0.5 * (t[1:] + t[:-1])
        v = c * np.diff(count[a:b]) / np.diff(t)
        acc[a:b] = np.interp(t, mid, uniform_filter1d(np.gradient(v, mid), 5, mode="nearest"))
    return acc


def _slip(  # noqa: PLR0917
    times: F64, count: I64, seg: I64, acc: F64, rtk: Odometry, good: npt.NDArray[np.bool_], c: float
) -> float:
    """Slip per m/s²: wheel distance against RTK over ~10-revolution chunks, regressed on acceleration.

    Ridge-regularised towards 0, so a drive without accelerations gives ~0 rather than noise.
    """
    s = rtk.at(times)
    xs, ys = [], []
    for i in range(0, len(times) - 10, 10):
        j = i + 10
        if seg[i] != seg[j] or not good[i : j + 1].all() or count[j] == count[i]:
            continue
        ys.append((s[j] - s[i]) / ((count[j] - count[i]) * c) - 1.0)
        xs.append(float(np.mean(acc[i : j + 1])))
    if len(xs) < 5:
        return 0.0
    x, y = np.array(xs) - np.mean(xs), np.array(ys) - np.mean(ys)
    return float(np.clip(-np.sum(x * y) / (np.sum(x * x) + 0.05 * len(x)), 0.0, 0.02))


def wheel_odometry(
    tactile_t: I64,
    tactile: F64,
    rtk: Odometry,
    gnss_t: I64,
    *,
    quality_t: I64 | None = None,
    quality_ok: npt.NDArray[np.bool_] | None = None,
    mode: str = "fused",
    max_gnss_gap_s: float = 0.3,
    max_bridge_s: float = 30.0,
    fit_m: float = 100.0,
) -> WheelResult:
    """s(t) from the wheel's turning (``mode`` fused | wheel), or None with the reason in ``info``."""
    info: dict[str, Any] = {"mode": "rtk"}
    tang = tactile[:, 1] if len(tactile) else np.zeros(0)
    if len(tang) < 1000 or len(rtk.t_ns) < 10:
        info["fallback"] = "too short for wheel odometry"
        return WheelResult(None, info=info)
    full = float(np.max(np.abs(tang)))
    clipped = float(np.mean(np.abs(tang) >= 0.99 * full)) if full > 0 else 1.0
    info["tangential_clipped"] = clipped
    if clipped > MAX_CLIPPED:
        info["fallback"] = f"saturated: {100 * clipped:.0f} % of tangential samples at full scale ({full:.1f} m/s²)"
        return WheelResult(None, info=info)
    times = patch_times(tactile_t, tactile, rtk)
    count, seg = revolutions(times)
    bad = _rtk_bad(gnss_t, quality_t, quality_ok, max_gnss_gap_s * 1e9)
    good = ~_inside(times, bad)
    fit_revs = max(round(fit_m / C_GUESS), 10)
    c0 = float(np.median(np.diff(rtk.at(times))[np.diff(count) == 1])) if len(times) > 2 else C_GUESS
    acc = _accel(times, count, seg, c0)
    # where RTK is good and the wheel accelerates hard, slip changes within a window: RTK gives s(t) there
    hard = good & (maximum_filter1d((np.abs(acc) > HARD_ACCEL).astype(np.int8), 5) > 0)  # ±2 revolutions
    pieces = seg + np.cumsum(np.diff(hard.astype(np.int8), prepend=0) != 0)
    times = smooth_times(times, count, pieces)
    slip = _slip(times, count, seg, acc, rtk, good, c0)
    # revolutions as the road sees them: a slipping wheel turns more than it rolls
    step = np.diff(count) * (1 - slip * 0.5 * (acc[1:] + acc[:-1]))
    turns = np.concatenate(([0.0], np.cumsum(np.where(np.diff(seg) == 0, step, 0.0))))
    info["slip_per_accel"] = round(slip, 5)
    circ = _circumference(times, turns, seg, rtk, good, fit_revs)
    valid = np.isfinite(circ)
    moving = np.abs(rtk.v_mps) >= 2.0
    dist = float(np.sum(np.abs(np.diff(rtk.s_m)) * moving[1:]))
    c_med = float(np.median(circ[valid])) if valid.any() else C_GUESS
    seen = 0.0
    if len(times) > 1:
        steps = np.diff(count)[np.diff(seg) == 0]
        v_at = np.abs(rtk.speed_at(times[1:][np.diff(seg) == 0]))
        seen = float(np.sum(steps[v_at >= 2.0])) * c_med
    coverage = seen / dist if dist > 0 else 0.0
    info.update(pulses=len(times), coverage=round(coverage, 4))
    if dist < 5 * c_med or coverage < MIN_COVERAGE or valid.sum() < 10:
        info["fallback"] = (
            f"no wheel phase in the tire signal: patch pulses for {100 * coverage:.0f} % of the revolutions "
            "RTK implies (a sensor not in the tire, or a dead one?)"
        )
        return WheelResult(None, info=info)
    spread = float(np.subtract(*np.percentile(circ[valid], [75, 25]))) / c_med
    info.update(circumference_m=round(c_med, 5), circumference_iqr=round(spread, 6))
    if not 0.5 < c_med < 4.0 or spread > 0.02:
        info["fallback"] = f"circumference inconsistent ({c_med:.3f} m, spread {100 * spread:.1f} %)"
        return WheelResult(None, info=info)
    if mode == "wheel":
        circ = np.full(len(times), c_med)
    else:
        order = np.flatnonzero(valid)
        circ = np.interp(times, times[order], circ[order])
    use = np.where(hard, -1, pieces)
    res = _fuse(times, turns, use, circ, rtk, bad, max_bridge_s, tactile_t, info | {"mode": mode})
    res.pulses, res.count, res.seg = times, count, seg
    return res


def _fuse(  # noqa: PLR0917
    times: F64,
    count: F64,
    seg: I64,
    circ: F64,
    rtk: Odometry,
    bad: list[tuple[int, int]],
    max_bridge_s: float,
    tactile_t: I64,
    info: dict[str, Any],
) -> WheelResult:
    """s(t) on a 10 ms grid: wheel segments (PCHIP through Σ C) joined by RTK, without jumps."""
    start = int(min(rtk.t_ns[0], tactile_t[0]))
    end = int(max(rtk.t_ns[-1], tactile_t[-1]))
    grid = np.arange(start, end + GRID_NS, GRID_NS, dtype=np.int64)
    gf = grid.astype(np.float64)
    s_rtk, v_rtk = rtk.at(grid), rtk.speed_at(grid)
    s = s_rtk.copy()
    v = v_rtk.copy()
    held = 0.0
    covered: list[tuple[int, int]] = []
    brk = np.flatnonzero(np.diff(seg) != 0) + 1
    bounds = list(zip(np.concatenate(([0], brk)).tolist(), np.concatenate((brk, [len(times)])).tolist(), strict=True))
    last_i = 0
    for a, b in bounds:
        if b - a < 10 or seg[a] < 0:  # short runs (a start from standstill, lost pulses): RTK
            continue
        tk = times[a:b]
        steps = np.diff(count[a:b]) * 0.5 * (circ[a + 1 : b] + circ[a : b - 1])
        sk = np.concatenate(([0.0], np.cumsum(steps)))
        i0, i1 = np.searchsorted(gf, [tk[0], tk[-1]], side="left")
        i1 = min(i1, len(grid))
        s[last_i:i0] = s_rtk[last_i:i0] + held  # between segments: RTK, continued
        base = float(np.interp(tk[0], gf, s_rtk)) + held
        spline = PchipInterpolator(tk, sk + base)
        s[i0:i1] = spline(gf[i0:i1])
        v[i0:i1] = spline.derivative()(gf[i0:i1]) * 1e9
        held = float(sk[-1] + base - np.interp(tk[-1], gf, s_rtk))
        last_i = i1
        covered.append((int(tk[0]), int(tk[-1])))
    s[last_i:] = s_rtk[last_i:] + held
    bridged = [
        (a, b) for a, b in bad if (b - a) <= max_bridge_s * 1e9 and any(ca <= a and b <= cb for ca, cb in covered)
    ]
    info["bridged_s"] = round(sum(b - a for a, b in bridged) / 1e9, 2)
    info["bridged"] = len(bridged)
    return WheelResult(Odometry(grid, s, v), bridged, info)
