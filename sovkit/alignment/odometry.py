"""Distance along the path, s(t), from RTK speed (trapezoid) with position as a cross-check.

Speed over ground is unsigned; the direction of travel comes from the course: after a
standstill, a course that turned by more than ``reverse_angle_deg`` means the car now
backs up, and distance decreases. s(t) is then piecewise linear between speed samples,
interpolated to any time; its inverse is only defined where the car moves forward.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

EARTH_A = 6378137.0
EARTH_E2 = 6.69437999014e-3

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]


def enu_from_wgs84(lat_deg: F64, lon_deg: F64, alt: F64, origin: tuple[float, float, float] | None = None) -> F64:
    """East/north/up metres [n, 3] of WGS84 positions around ``origin`` (default: the first)."""
    lat, lon = np.radians(lat_deg), np.radians(lon_deg)

    def ecef(la: F64, lo: F64, h: F64) -> F64:
        n = EARTH_A / np.sqrt(1 - EARTH_E2 * np.sin(la) ** 2)
        return np.stack(
            [
                (n + h) * np.cos(la) * np.cos(lo),
                (n + h) * np.cos(la) * np.sin(lo),
                (n * (1 - EARTH_E2) + h) * np.sin(la),
            ],
            axis=-1,
        )

    o = origin if origin is not None else (float(lat_deg[0]), float(lon_deg[0]), float(alt[0]))
    la0, lo0 = np.radians(o[0]), np.radians(o[1])
    d = ecef(lat, lon, alt) - ecef(np.array(la0), np.array(lo0), np.array(o[2]))
    east = -np.sin(lo0) * d[:, 0] + np.cos(lo0) * d[:, 1]
    north = -np.sin(la0) * np.cos(lo0) * d[:, 0] - np.sin(la0) * np.sin(lo0) * d[:, 1] + np.cos(la0) * d[:, 2]
    up = np.cos(la0) * np.cos(lo0) * d[:, 0] + np.cos(la0) * np.sin(lo0) * d[:, 1] + np.sin(la0) * d[:, 2]
    return np.stack([east, north, up], axis=1)


class SpeedSign:
    """The direction of travel, sample by sample (a stateful walk, so a live stream continues it).

    After a standstill, a course that turned by more than ``reverse_angle_deg`` means the car
    now backs up; a direction change can only happen through a stop.
    """

    def __init__(self, *, moving: float = 0.3, reverse_angle_deg: float = 120.0) -> None:
        self.moving, self.reverse_angle_deg = moving, reverse_angle_deg
        self.heading: float | None = None  # course while moving forward
        self.reversing = False
        self.stopped = True

    def signs(self, speed: F64, course_deg: F64) -> F64:
        """+1 / -1 for each of the next samples.

        The direction can only flip at the first moving sample after a stop, so the walk goes
        from one such run of moving samples to the next; each run and the stop after it keep one sign.
        """
        sign = np.empty_like(speed)
        if not len(speed):
            return sign
        still = (speed < self.moving) | ~np.isfinite(course_deg)
        moving = ~still
        starts = np.flatnonzero(moving & np.concatenate(([True], still[:-1])))  # first moving samples of runs
        ends = np.flatnonzero(moving & np.concatenate((still[1:], [True])))  # last moving samples of runs
        sign[: starts[0] if len(starts) else len(speed)] = -1.0 if self.reversing else 1.0
        bounds = [*starts.tolist(), len(speed)]
        for r, (a, e) in enumerate(zip(starts.tolist(), ends.tolist(), strict=True)):
            c = float(course_deg[a])
            if self.heading is None:
                self.heading = c
            diff = abs((c - (self.heading + (180.0 if self.reversing else 0.0)) + 180.0) % 360.0 - 180.0)
            if (self.stopped or a > 0) and diff > self.reverse_angle_deg:  # a > 0: a still sample came before
                self.reversing = not self.reversing
            last = float(course_deg[e])
            self.heading = (last + 180.0) % 360.0 if self.reversing else last
            sign[a : bounds[r + 1]] = -1.0 if self.reversing else 1.0
        self.stopped = bool(still[-1])
        return sign


def signed_speed(speed: F64, course_deg: F64, *, moving: float = 0.3, reverse_angle_deg: float = 120.0) -> F64:
    """Speed with a sign: negative while the car reverses (course flipped after a stop)."""
    return speed * SpeedSign(moving=moving, reverse_angle_deg=reverse_angle_deg).signs(speed, course_deg)


def trapezoid(t_ns: I64, v: F64, s_start: float = 0.0) -> F64:
    """Distances at ``t_ns`` by trapezoidal integration of ``v`` from ``s_start`` at ``t_ns[0]``.

    A running sum from ``s_start``: continuing a stream from its last sample (prepended) gives
    bit for bit what integrating the whole stream at once gives.
    """
    dt = np.diff(t_ns) / 1e9
    return np.cumsum(np.concatenate(([s_start], 0.5 * (v[1:] + v[:-1]) * dt)))


def speed_at_exposure(t_ns: I64, v: F64, t0_ns: npt.ArrayLike) -> F64:
    """The model's speed condition: ``v`` of the newest speed epoch at or before each exposure ``t0_ns``.

    A zero-order hold of the RTK odometry's signed speed (``t_ns`` ascending, as in
    :meth:`Odometry.from_speed`): no interpolation toward the next epoch, nothing after t0,
    so a live stream (:meth:`sovkit.alignment.streaming.StreamingAligner.distance_ahead`)
    has it as soon as that epoch has arrived. NaN where no epoch precedes t0.
    """
    t0 = np.asarray(t0_ns, dtype=np.int64)
    i = np.searchsorted(np.asarray(t_ns, dtype=np.int64), t0, side="right") - 1
    vv = np.asarray(v, dtype=np.float64)
    if not len(vv):
        return np.full(t0.shape, np.nan)
    return np.where(i >= 0, vv[np.maximum(i, 0)], np.nan)


@dataclass
class Odometry:
    """s(t) at the GNSS antenna: times (ns) and distances (m) at the speed samples."""

    t_ns: I64
    s_m: F64
    v_mps: F64  # signed speed at those times
    _s_max: F64 | None = field(default=None, repr=False, compare=False)
    _t_f: F64 | None = field(default=None, repr=False, compare=False)

    def _tf(self) -> F64:
        if self._t_f is None:
            self._t_f = self.t_ns.astype(np.float64)
        return self._t_f

    @classmethod
    def from_speed(cls, t_ns: I64, speed: F64, course_deg: F64 | None = None) -> Odometry:
        """Trapezoidal integration of (signed) speed."""
        order = np.argsort(t_ns, kind="stable")
        t, v = t_ns[order], speed[order]
        if course_deg is not None:
            v = signed_speed(v, course_deg[order])
        return cls(t, trapezoid(t, v), v)

    @classmethod
    def from_positions(cls, t_ns: I64, enu: F64) -> Odometry:
        """Distance as the cumulative length of the horizontal track (fallback without speed)."""
        order = np.argsort(t_ns, kind="stable")
        t, p = t_ns[order], enu[order, :2]
        step = np.hypot(*np.diff(p, axis=0).T)
        s = np.concatenate(([0.0], np.cumsum(step)))
        dt = np.maximum(np.diff(t) / 1e9, 1e-9)
        v = np.concatenate(([0.0], step / dt))
        return cls(t, s, v)

    def at(self, t_ns: npt.ArrayLike) -> F64:
        """s at any time (linear between samples, clamped at the ends)."""
        return np.interp(np.asarray(t_ns, dtype=np.float64), self._tf(), self.s_m)

    def speed_at(self, t_ns: npt.ArrayLike) -> F64:
        """Signed speed at any time."""
        return np.interp(np.asarray(t_ns, dtype=np.float64), self._tf(), self.v_mps)

    def times_at(self, s: npt.ArrayLike, after_ns: npt.ArrayLike) -> I64:
        """Vectorised :meth:`time_at`; -1 where s is never reached."""
        s = np.asarray(s, dtype=np.float64)
        after = np.broadcast_to(np.asarray(after_ns, dtype=np.int64), s.shape)
        if self._s_max is None:
            self._s_max = np.maximum.accumulate(self.s_m)
        n = len(self.s_m)
        i0 = np.searchsorted(self.t_ns, after, side="right")
        j = np.searchsorted(self._s_max, s, side="left")
        jc = np.clip(j, 1, n - 1)
        s0, s1 = self.s_m[jc - 1], self.s_m[jc]
        t0, t1 = self.t_ns[jc - 1], self.t_ns[jc]
        with np.errstate(divide="ignore", invalid="ignore"):
            frac = np.where(s1 != s0, (s - s0) / (s1 - s0), 0.0)
        t = (t0 + frac * (t1 - t0)).astype(np.int64)
        fast = (j < n) & (j >= i0) & (j > 0) & (s0 < s) & (s <= s1) & (t >= after)
        out = np.where(fast, t, -1)
        for k in np.flatnonzero(~fast & (j < n)).tolist():  # the general case, one by one
            found = self.time_at(float(s[k]), int(after[k]))
            out[k] = -1 if found is None else found
        return out

    def time_at(self, s: float, after_ns: int) -> int | None:
        """First time after ``after_ns`` at which s(t) reaches ``s`` (None if never)."""
        i0 = int(np.searchsorted(self.t_ns, after_ns, side="right"))
        if self._s_max is None:
            self._s_max = np.maximum.accumulate(self.s_m)
        j = int(np.searchsorted(self._s_max, s, side="left"))
        if j >= len(self.s_m):
            return None
        if j >= i0 and j > 0 and self.s_m[j - 1] < s <= self.s_m[j]:
            # the first new maximum reaching s lies after after_ns: interpolate there (fast path)
            s0, s1 = self.s_m[j - 1], self.s_m[j]
            t0, t1 = self.t_ns[j - 1], self.t_ns[j]
            t = int(t0 + (s - s0) / (s1 - s0) * (t1 - t0))
            if t >= after_ns:
                return t
        seg_s = self.s_m[max(i0 - 1, 0) :]
        seg_t = self.t_ns[max(i0 - 1, 0) :]
        above = np.flatnonzero(seg_s >= s)
        if len(above) == 0:
            return None
        j = int(above[0])
        if j == 0:
            return int(max(seg_t[0], after_ns))
        s0, s1 = seg_s[j - 1], seg_s[j]
        frac = (s - s0) / (s1 - s0) if s1 != s0 else 0.0
        return int(seg_t[j - 1] + frac * (seg_t[j] - seg_t[j - 1]))


def drift_report(speed_odo: Odometry, position_odo: Odometry) -> dict[str, float]:
    """How far speed integration and the position track disagree over the log."""
    common = position_odo.at(speed_odo.t_ns) - position_odo.s_m[0]
    diff = (speed_odo.s_m - speed_odo.s_m[0]) - common
    total = float(abs(speed_odo.s_m[-1] - speed_odo.s_m[0]))
    return {
        "distance_speed_m": total,
        "distance_position_m": float(position_odo.s_m[-1] - position_odo.s_m[0]),
        "max_abs_diff_m": float(np.max(np.abs(diff))) if len(diff) else 0.0,
        "end_diff_m": float(diff[-1]) if len(diff) else 0.0,
        "end_diff_percent": float(100 * diff[-1] / total) if total > 0 else 0.0,
    }
