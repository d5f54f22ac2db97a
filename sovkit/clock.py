"""Clock model: map a device's own counter onto the host timeline.

Host receive times are the device times plus a latency that is never negative and is
usually small but jittery (USB polling, scheduling). The model therefore fits the *lower
envelope* of (device time, host receive time): per bucket of device time it keeps the
observation with the smallest latency and fits the line under all those minima that is
closest to them on average (an edge of their lower convex hull, so late buckets cannot
pull it); the slope is shrunk towards zero while the fit is short and noisy (100 ppm
prior), and the offset puts the line through the lowest point. Old buckets leave a sliding window,
so a slowly changing drift is followed. Counters are unwrapped with the host's elapsed
time as a hint, and a counter that jumps (device reset) starts a new segment.
"""

from __future__ import annotations

import itertools
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

MAX_DRIFT = 2e-3  # |drift| above 2000 ppm is not a crystal, it is a bad fit
DRIFT_PRIOR = 100e-6  # typical crystal tolerance; short fits are shrunk towards zero drift
NOISE_FLOOR_NS = 20_000.0


@dataclass(frozen=True, slots=True)
class Observation:
    """Result of :meth:`ClockModel.observe`."""

    device_ns: int  # unwrapped device time, ns since the segment's first counter value
    segment: int  # increments on every reset
    reset: bool  # this observation started a new segment


@dataclass(frozen=True, slots=True)
class ClockFit:
    """host = host_ref + (dev - dev_ref) * (1 + drift) + offset_ns."""

    dev_ref: int
    host_ref: int
    offset_ns: float
    drift: float

    def to_host(self, device_ns: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Map unwrapped device ns to host ns (vectorised)."""
        dev = np.asarray(device_ns, dtype=np.int64) - self.dev_ref
        mapped = dev.astype(np.float64) * self.drift + self.offset_ns
        return self.host_ref + dev + np.rint(mapped).astype(np.int64)


class ClockModel:
    """Fit offset and drift of a device clock against host receive times.

    ``tick_ns`` is the counter's tick, ``wrap_ticks`` its modulus (``None`` if it never
    wraps). A residual latency above ``max_latency_ns`` or a device time more than
    ``max_lead_ns`` ahead of the host means the counter jumped: a reset.
    """

    def __init__(
        self,
        *,
        tick_ns: int = 1000,
        wrap_ticks: int | None = 1 << 32,
        bucket_ns: int = 250_000_000,
        window_ns: int = 30_000_000_000,
        max_latency_ns: int = 2_000_000_000,
        max_lead_ns: int = 20_000_000,
    ) -> None:
        self.tick_ns = tick_ns
        self.wrap_ticks = wrap_ticks
        self.bucket_ns = bucket_ns
        self.window_ns = window_ns
        if wrap_ticks is not None:
            # a reset must not look like a plausible latency after unwrapping
            max_latency_ns = min(max_latency_ns, wrap_ticks * tick_ns // 4)
        self.max_latency_ns = max_latency_ns
        self.max_lead_ns = max_lead_ns
        self.segment = -1
        self.resets = 0
        self._fits: dict[int, ClockFit] = {}
        self._last_raw = 0
        self._last_ticks = 0
        self._last_host = 0
        self._base_ticks = 0
        self._buckets: deque[tuple[int, int, int]] = deque()  # (index, dev_rel, offset)
        self._fit_floor = 0.0  # the fit's offset at the newest point

    @property
    def fit(self) -> ClockFit:
        """The current segment's fit (raises if nothing was observed)."""
        return self._fits[self.segment]

    def fit_for(self, segment: int) -> ClockFit:
        """The latest fit of ``segment`` (kept for the last few segments)."""
        return self._fits[segment]

    def unwrap(self, raw_ticks: int, host_ns: int) -> int:
        """Unwrapped ticks for ``raw_ticks`` given the host time it arrived at."""
        delta = raw_ticks - self._last_raw
        if self.wrap_ticks is not None:
            wrap = self.wrap_ticks
            delta %= wrap
            expected = (host_ns - self._last_host) / self.tick_ns
            delta += round((expected - delta) / wrap) * wrap
        return self._last_ticks + delta

    def observe(self, raw_ticks: int, host_ns: int) -> Observation:
        """Add one (device counter, host receive time) pair; return the unwrapped time."""
        reset = False
        if self.segment < 0:
            self._start_segment(raw_ticks, host_ns)
            ticks = raw_ticks
        else:
            ticks = self.unwrap(raw_ticks, host_ns)
            dev = (ticks - self._base_ticks) * self.tick_ns
            residual = host_ns - int(self.fit.to_host(dev))
            if residual > self.max_latency_ns or residual < -self.max_lead_ns:
                self.resets += 1
                reset = True
                self._start_segment(raw_ticks, host_ns)
                ticks = raw_ticks
        self._last_raw, self._last_ticks, self._last_host = raw_ticks, ticks, host_ns
        dev_ns = (ticks - self._base_ticks) * self.tick_ns
        self._add_point(dev_ns, host_ns)
        return Observation(dev_ns, self.segment, reset)

    def to_host(self, device_ns: npt.ArrayLike, segment: int | None = None) -> npt.NDArray[np.int64]:
        """Map unwrapped device ns of ``segment`` (default: current) to host ns."""
        return self._fits[self.segment if segment is None else segment].to_host(device_ns)

    # internals -----------------------------------------------------------------------

    def _start_segment(self, raw_ticks: int, host_ns: int) -> None:
        self.segment += 1
        self._base_ticks = raw_ticks
        self._buckets.clear()
        self._fits[self.segment] = ClockFit(0, host_ns, 0.0, 0.0)
        for old in [s for s in self._fits if s < self.segment - 4]:
            del self._fits[old]

    def _add_point(self, dev_ns: int, host_ns: int) -> None:
        fit = self.fit
        dev_rel = dev_ns - fit.dev_ref
        offset = host_ns - fit.host_ref - dev_rel
        index = dev_rel // self.bucket_ns
        buckets = self._buckets
        if buckets and buckets[-1][0] == index:
            if offset >= buckets[-1][2]:
                return
            buckets[-1] = (index, dev_rel, offset)
            if len(buckets) > 4 and offset >= self._fit_floor:
                return  # refit when the bucket closes; early on, or below the line: now
        else:
            buckets.append((index, dev_rel, offset))
            while buckets and (index - buckets[0][0]) * self.bucket_ns > self.window_ns:
                buckets.popleft()
        self._refit()
        fit = self.fit
        self._fit_floor = fit.offset_ns + fit.drift * dev_rel

    def _refit(self) -> None:
        fit = self.fit
        pts = np.array(self._buckets, dtype=np.float64)
        x, y = pts[:, 1], pts[:, 2]
        drift = 0.0
        if len(pts) >= 4:
            slope = _envelope_slope(x, y)
            excess = y - slope * x
            excess -= excess.min()
            noise = max(NOISE_FLOOR_NS, float(np.median(excess)))
            xm = x - x.mean()
            var_slope = noise**2 / float(np.dot(xm, xm))
            # shrink a short, noisy slope towards 0 (prior: crystals are within ~100 ppm)
            drift = slope * DRIFT_PRIOR**2 / (DRIFT_PRIOR**2 + var_slope)
            drift = max(-MAX_DRIFT, min(MAX_DRIFT, drift))
        offset = float(np.min(y - drift * x))
        self._fits[self.segment] = ClockFit(fit.dev_ref, fit.host_ref, offset, drift)


def _envelope_slope(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> float:
    """Slope of the line below all points that is closest to them on average.

    Minimising sum(y - line) subject to y >= line puts the line on the edge of the lower
    convex hull that spans mean(x); points above the hull (late buckets) cannot move it.
    """
    hull: list[int] = []
    for i in range(len(x)):  # x is increasing: Andrew's monotone chain, lower half
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (y[b] - y[a]) * (x[i] - x[a]) >= (y[i] - y[a]) * (x[b] - x[a]):
                hull.pop()
            else:
                break
        hull.append(i)
    xm = float(x.mean())
    for a, b in itertools.pairwise(hull):
        if x[a] <= xm <= x[b]:
            return float((y[b] - y[a]) / (x[b] - x[a]))
    return 0.0
