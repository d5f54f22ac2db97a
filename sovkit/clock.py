"""Clock model: map a device's own counter onto the host timeline.

Host receive times are the device times plus a latency that is never negative and is
usually small but jittery (USB polling, scheduling). The model therefore fits the *lower
envelope* of (device time, host receive time): per bucket of device time it keeps the
observation with the smallest latency and fits the line under all those minima that is
closest to them on average (an edge of their lower convex hull, so late buckets cannot
pull it); the slope is shrunk towards zero while the fit is short and noisy (100 ppm
prior), and the offset puts the line through the lowest point. Old buckets leave a sliding window,
so a slowly changing drift is followed. Counters are unwrapped with the fit as the hint
(as many wraps as keep the frame at or behind the host's time: the least latency), and a
counter that jumps (device reset) starts a new segment.

Corners the model survives by construction: a short counter (16 bits at 10 µs wraps every
655 ms) whose host hint is inflated by a host stall is unwrapped as the next contiguous
step when its step matches the recent ones, or is a whole multiple of them (frames lost in
the stall) that one more wrap cannot explain (a stall is latency, not a reset); an
observation behind the newest device time (late, or a corrupted counter) is reported as
``late`` and never enters the fit, and two in a row are a reset (so is a late one followed
by a jump that goes on from it: a restart whose step back is right at ``max_latency_ns``,
where jitter puts its first frame on one side and the next on the other); with
``confirm_resets`` a jump off the line is a reset only once the next observation goes on
from it: a lone one is reported ``late`` too (a corrupted counter, e.g. an slcan line
spliced by lost bytes, must not end a segment: a reset does not count the frames lost
around it, so every later sample would be misnumbered); the fits of ended
segments stay for ``retain_ns`` of host time, and the current fit is always stored
before the segment number moves, so a reader in another thread never misses it.
"""

from __future__ import annotations

import itertools
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

MAX_DRIFT = 2e-3  # |drift| above 2000 ppm is not a crystal, it is a bad fit
DRIFT_PRIOR = 100e-6  # typical crystal tolerance; short fits are shrunk towards zero drift
NOISE_FLOOR_NS = 20_000.0
MAX_RETAINED = 4096  # ended segments kept at most (a burst of resets inside the hold)
MAX_LOST_STEPS = 16  # frames lost inside a host stall that a short counter still bridges


@dataclass(frozen=True, slots=True)
class Observation:
    """Result of :meth:`ClockModel.observe`."""

    device_ns: int  # unwrapped device time, ns since the segment's first counter value
    segment: int  # increments on every reset
    reset: bool  # this observation started a new segment
    late: bool = False  # behind the newest device time of its segment: not used in the fit
    # set when this observation confirmed a restart that the previous (late) observation began:
    # the previous one is the first of the new segment (device time 0), not a stale frame
    restarted_at: Observation | None = None


@dataclass(frozen=True, slots=True)
class ClockFit:
    """host = host_ref + (dev - dev_ref) * (1 + drift) + offset_ns."""

    dev_ref: int
    host_ref: int
    offset_ns: float
    drift: float

    def to_host(self, device_ns: npt.ArrayLike) -> npt.NDArray[np.int64]:
        """Map unwrapped device ns to host ns (vectorised)."""
        dev = np.asarray(device_ns, dtype=np.int64) - self.dev_ref  # floats: truncated
        mapped = dev * self.drift
        mapped += self.offset_ns
        out: npt.NDArray[np.int64] = np.rint(mapped).astype(np.int64)
        out += dev
        out += self.host_ref
        return out

    def to_host_one(self, device_ns: int) -> int:
        """:meth:`to_host` of one device time, without numpy (same float64 arithmetic and rounding)."""
        dev = device_ns - self.dev_ref
        return self.host_ref + dev + round(float(dev) * self.drift + self.offset_ns)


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
        retain_ns: int = 10_000_000_000,
        confirm_resets: bool = False,
    ) -> None:
        self.tick_ns = tick_ns
        self.wrap_ticks = wrap_ticks
        self.bucket_ns = bucket_ns
        self.window_ns = window_ns
        # a stall (latency) up to this long is accepted for a contiguous counter step
        self.max_stall_ns = max_latency_ns
        self.wrap_ns = None if wrap_ticks is None else wrap_ticks * tick_ns
        if self.wrap_ns is not None:
            # after a jump, a reset must not look like a plausible latency after unwrapping
            max_latency_ns = min(max_latency_ns, self.wrap_ns // 4)
        self.max_latency_ns = max_latency_ns
        self.max_lead_ns = max_lead_ns
        self.retain_ns = retain_ns
        # a jump is a reset only when the next observation confirms it (the caller holds a
        # late observation until the next one, as TireSampleStream does)
        self.confirm_resets = confirm_resets
        self.segment = -1
        self.resets = 0
        self.late = 0  # behind the newest device time, or a lone jump (not used in the fit)
        self.stalls = 0  # contiguous steps accepted with a latency above max_latency_ns
        self._fits: dict[int, ClockFit] = {}
        self._ended: dict[int, int] = {}  # ended segment -> host ns of its end
        self._issued: dict[int, int] = {}  # segment -> last stamp issued by stamp()
        self._last_raw = 0
        self._last_ticks = 0
        self._last_host = 0
        self._base_ticks = 0
        self._step = 0  # ticks between the last two in-order observations
        self._late_run = 0
        self._late_first = (0, 0)  # (raw ticks, host ns) of the first observation of a late run
        self._late_jump = False  # the pending late observation is a jump off the line, not behind it
        self._elevated_since: int | None = None
        self._buckets: deque[tuple[int, int, int]] = deque()  # (index, dev_rel, offset)
        self._fit_floor = 0.0  # the fit's offset at the newest point
        self.last_latency_ns = 0  # receive time minus stamp of the newest in-order observation

    @property
    def fit(self) -> ClockFit:
        """The current segment's fit (raises KeyError if nothing was observed)."""
        return self._fits[self.segment]

    def fit_for(self, segment: int) -> ClockFit:
        """The latest fit of ``segment`` (KeyError once it left the retention)."""
        return self._fits[segment]

    def fit_or(self, segment: int, default: ClockFit) -> ClockFit:
        """The latest fit of ``segment``, or ``default`` if it is no longer kept."""
        return self._fits.get(segment, default)

    def unwrap(self, raw_ticks: int, host_ns: int) -> int:
        """Unwrapped ticks for ``raw_ticks`` given the host time it arrived at."""
        return self._unwrap(raw_ticks, host_ns)[0]

    def _unwrap(self, raw_ticks: int, host_ns: int) -> tuple[int, bool]:
        """(ticks, contiguous): contiguous when the step matches the recent steps."""
        delta = raw_ticks - self._last_raw
        if self.wrap_ticks is None:
            return self._last_ticks + delta, False
        wrap = self.wrap_ticks
        delta %= wrap
        if 0 < delta <= self._step + self._step // 2 and self._step < wrap // 4:
            # the next frame after a pause: take the step, not the host's elapsed time, which
            # a host stall inflates (a gap of whole wraps plus one step is not resolvable)
            return self._last_ticks + delta, True
        if self.segment < 0 or self.wrap_ns is None:
            expected = (host_ns - self._last_host) / self.tick_ns
            return self._last_ticks + delta + round((expected - delta) / wrap) * wrap, False
        # as many wraps as keep the frame at or behind the host's time through the fit (a
        # latency is never negative): the reading with the least latency. The host's time since
        # the last frame is no hint inside a backlog, where the frames of a stall arrive together
        fit = self._fits[self.segment]
        ahead = int(fit.to_host((self._last_ticks + delta - self._base_ticks) * self.tick_ns)) - host_ns
        wraps = math.floor((self.max_lead_ns - ahead) / (self.wrap_ns * (1.0 + fit.drift)))
        if wraps == 0 and self._whole_steps(delta):
            return self._last_ticks + delta, True  # frames lost inside a stall: latency, not a reset
        return self._last_ticks + delta + wraps * wrap, False

    def _whole_steps(self, delta: int) -> bool:
        """``delta`` is 2..MAX_LOST_STEPS recent steps, to a tick each.

        With no wrap possible, a step like that after a stall of over half a wrap is frames
        lost in the stall (a 510 ms reader stall with one frame dropped: 2 steps of a 655 ms
        counter); without this rule the latency above ``max_latency_ns`` made it a reset, and
        a reset does not count lost samples.
        """
        step = self._step
        if not step or step >= (self.wrap_ticks or 0) // 4:
            return False
        k = round(delta / step)
        return 2 <= k <= MAX_LOST_STEPS and abs(delta - k * step) <= max(2, k)

    def observe(self, raw_ticks: int, host_ns: int) -> Observation:
        """Add one (device counter, host receive time) pair; return the unwrapped time."""
        if self.segment < 0:
            return self._reset(raw_ticks, host_ns, count=False)
        ticks, contiguous = self._unwrap(raw_ticks, host_ns)
        dev = (ticks - self._base_ticks) * self.tick_ns
        residual = host_ns - self.fit.to_host_one(dev)
        limit = self.max_stall_ns if contiguous else self.max_latency_ns
        if residual > limit or residual < -self.max_lead_ns:
            if self._late_run and self._follows_late(raw_ticks, host_ns):
                # the late one before was the device's first frame after a restart that came
                # about max_latency_ns of counter back (which side of it is jitter)
                return self._restart_at_first_late(raw_ticks, host_ns)
            if self.confirm_resets:
                return self._pending_late(raw_ticks, host_ns, dev, jump=True)
            return self._reset(raw_ticks, host_ns)
        if ticks < self._last_ticks:  # behind the newest: a late frame or a corrupted counter
            if self._late_jump:  # a lone jump before, then one behind the line: that one was stale
                self._late_run = 0
            self._late_run += 1
            if self._late_run >= 2:  # the counter really went back: the device restarted
                return self._restart_at_first_late(raw_ticks, host_ns)
            return self._pending_late(raw_ticks, host_ns, dev, jump=False)
        self._late_run, self._late_jump = 0, False
        if self._stuck_a_wrap_late(residual, host_ns):
            return self._reset(raw_ticks, host_ns)
        if residual > self.max_latency_ns:
            self.stalls += 1
        if ticks > self._last_ticks:
            self._step = ticks - self._last_ticks
        self._last_raw, self._last_ticks, self._last_host = raw_ticks, ticks, host_ns
        self._add_point(dev, host_ns)
        self.last_latency_ns = host_ns - self.fit.to_host_one(dev)
        return Observation(dev, self.segment, False)

    def counters(self) -> dict[str, float]:
        """Drift of the current fit (ppm) and the newest observation's receive-minus-stamp (ms)."""
        if self.segment < 0:
            return {"clock_drift_ppm": 0.0, "clock_offset_ms": 0.0}
        return {
            "clock_drift_ppm": round(self.fit.drift * 1e6, 3),
            "clock_offset_ms": round(self.last_latency_ns / 1e6, 3),
        }

    def to_host(self, device_ns: npt.ArrayLike, segment: int | None = None) -> npt.NDArray[np.int64]:
        """Map unwrapped device ns of ``segment`` (default: current) to host ns."""
        return self._fits[self.segment if segment is None else segment].to_host(device_ns)

    def stamp(self, device_ns: npt.ArrayLike, segment: int, fallback: ClockFit) -> npt.NDArray[np.int64]:
        """Stamps for device times of ``segment`` issued in device order, monotone per segment.

        Uses the segment's latest fit (``fallback`` once it left the retention); a refit
        that lowered the line cannot put a stamp before one already issued.
        """
        out = self._fits.get(segment, fallback).to_host(device_ns)
        if len(out) == 0:
            return out
        last = self._issued.get(segment)
        if last is not None:
            np.maximum(out, last, out=out)
        self._issued[segment] = int(out[-1])
        return out

    # internals -----------------------------------------------------------------------

    def _stuck_a_wrap_late(self, residual: int, host_ns: int) -> bool:
        """A latency above half a wrap that never comes down was a gap of whole wraps read as one step."""
        if self.wrap_ns is None or self.wrap_ns >= self.max_stall_ns or residual <= self.wrap_ns // 2:
            self._elevated_since = None
            return False
        if self._elevated_since is None:
            self._elevated_since = host_ns
        return host_ns - self._elevated_since > self.max_stall_ns  # a backlog drains sooner

    def _pending_late(self, raw_ticks: int, host_ns: int, dev: int, *, jump: bool) -> Observation:
        """Not in the fit: stale unless the next observation goes on from it (a restart at it)."""
        self._late_run, self._late_jump = 1 if jump else self._late_run, jump
        self.late += 1
        self._late_first = (raw_ticks, host_ns)
        return Observation(dev, self.segment, False, late=True)

    def _follows_late(self, raw_ticks: int, host_ns: int) -> bool:
        """This observation goes on from the pending late one, as the next frames of a new segment."""
        first_raw, first_host = self._late_first
        delta = raw_ticks - first_raw
        if self.wrap_ticks is not None:
            delta %= self.wrap_ticks
        residual = host_ns - first_host - delta * self.tick_ns
        return delta > 0 and -self.max_lead_ns <= residual <= self.max_latency_ns

    def _restart_at_first_late(self, raw_ticks: int, host_ns: int) -> Observation:
        """Two behind the newest in a row, or a late one and a jump going on from it: a restart at the first.

        The new segment starts at the first of them (it was not stale after all: it is no
        longer counted as late), and this one is observed inside it.
        """
        first_raw, first_host = self._late_first
        self.late -= 1
        head = self._reset(first_raw, first_host)
        obs = self.observe(raw_ticks, host_ns)
        if obs.reset or obs.late:  # not consistent with the first either: that one stays a lone frame
            return obs
        return Observation(obs.device_ns, obs.segment, obs.reset, obs.late, restarted_at=head)

    def _reset(self, raw_ticks: int, host_ns: int, *, count: bool = True) -> Observation:
        if count:
            self.resets += 1
        self._start_segment(raw_ticks, host_ns)
        self._last_raw, self._last_ticks, self._last_host = raw_ticks, raw_ticks, host_ns
        self._step, self._late_run, self._late_jump, self._elevated_since = 0, 0, False, None
        self._add_point(0, host_ns)
        return Observation(0, self.segment, count)

    def _start_segment(self, raw_ticks: int, host_ns: int) -> None:
        new = self.segment + 1
        self._fits[new] = ClockFit(0, host_ns, 0.0, 0.0)  # stored before the segment moves
        if self.segment >= 0:
            self._ended[self.segment] = host_ns
        self._base_ticks = raw_ticks
        self._buckets.clear()
        self.segment = new
        # ended segments stay while frames held from them may still need their fit
        for old, ended in list(self._ended.items()):
            if host_ns - ended > self.retain_ns or len(self._ended) > MAX_RETAINED:
                del self._ended[old]
                self._fits.pop(old, None)
                self._issued.pop(old, None)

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
            noise = max(NOISE_FLOOR_NS, _median(excess.tolist()))
            xm = x - x.mean()
            var_slope = noise**2 / float(np.dot(xm, xm))
            # shrink a short, noisy slope towards 0 (prior: crystals are within ~100 ppm)
            drift = slope * DRIFT_PRIOR**2 / (DRIFT_PRIOR**2 + var_slope)
            drift = max(-MAX_DRIFT, min(MAX_DRIFT, drift))
        offset = float(np.min(y - drift * x))
        self._fits[self.segment] = ClockFit(fit.dev_ref, fit.host_ref, offset, drift)


def _median(values: list[float]) -> float:
    """``np.median`` of a short list (the same float64 result, without numpy's per-call cost)."""
    v = sorted(values)
    mid = len(v) // 2
    return v[mid] if len(v) % 2 else (v[mid - 1] + v[mid]) / 2


def _envelope_slope(x: npt.NDArray[np.float64], y: npt.NDArray[np.float64]) -> float:
    """Slope of the line below all points that is closest to them on average.

    Minimising sum(y - line) subject to y >= line puts the line on the edge of the lower
    convex hull that spans mean(x); points above the hull (late buckets) cannot move it.
    """
    xs, ys = x.tolist(), y.tolist()  # Python floats: the same float64 arithmetic, 4x faster to index
    hull: list[int] = []
    for i, (xi, yi) in enumerate(zip(xs, ys, strict=True)):  # x is increasing: Andrew's monotone chain, lower half
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            if (ys[b] - ys[a]) * (xi - xs[a]) >= (yi - ys[a]) * (xs[b] - xs[a]):
                hull.pop()
            else:
                break
        hull.append(i)
    xm = float(x.mean())
    for a, b in itertools.pairwise(hull):
        if xs[a] <= xm <= xs[b]:
            return float((ys[b] - ys[a]) / (xs[b] - xs[a]))
    return 0.0
