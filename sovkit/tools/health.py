"""Health of the streams in a log: rates and gaps from measured times, clock, GNSS, verdicts.

Everything here works on arrays (:class:`sovkit.alignment.mcap_fast.TopicArrays`), so a
long drive costs a few numpy passes. Rates and gaps use ``publish_time`` (the header
stamp, the measured time), never the receive time: a device whose first samples arrive
in one burst has the right rate. A stream's verdict is ``ok``, ``degraded`` (with every
reason) or ``missing`` (its topic is absent or empty, or its driver failed).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.mcap_fast import TopicArrays

OK, DEGRADED, MISSING = "ok", "degraded", "missing"
GAP_FACTOR = 1.8  # an interval longer than this many median intervals is a gap
RATE_TOLERANCE = 0.02  # measured rate below (1 - this) x the configured rate is degraded
END_SLACK_S = 3.0  # a stream that ends (or starts) this long before (after) the log is degraded
TREND_MIN_S = 30  # seconds of log before the latency trend is reported
OUTAGE_S = 1.0  # GNSS: no fix (quality 0) or no epoch for this long is an outage
MIN_RTK_FIXED = 0.5  # GNSS: an RTK stream with less RTK-fixed share than this is degraded
QUALITY_NAMES = {
    0: "invalid",
    1: "gps",
    2: "dgps",
    3: "pps",
    4: "rtk_fixed",
    5: "rtk_float",
    6: "dead_reckoning",
    7: "manual",
    8: "simulation",
}
# driver counters that make a stream degraded when non-zero (summary or last diagnostics)
PROBLEM_COUNTERS = (
    "samples_lost",
    "frames_lost",
    "frames_dropped",
    "crc_errors",
    "rejected",
    "reconnects",
    "resets",
    "epochs_missed",
    "error_frames",
    "bus_off",
    "decode_errors",
    "sequence_gaps",
)


@dataclass
class TopicHealth:
    """Timing of one topic from its measured times (ns, host timeline)."""

    topic: str
    schema: str
    messages: int = 0
    first_ns: int = 0  # publish_time
    last_ns: int = 0
    rate_hz: float = 0.0  # messages per second of measured time
    receive_rate_hz: float = 0.0  # the same from log_time (what `sov info` used to show)
    interval_ms: float = 0.0  # median interval of the measured times
    gaps: int = 0  # intervals > GAP_FACTOR x median
    longest_gap_s: float = 0.0
    sequence_gaps: int = 0  # jumps in the MCAP sequence field
    sequence_missing: int = 0  # messages those jumps skipped
    stamp_backwards: int = 0  # measured times that went back, in file order
    latency_ms: float = 0.0  # median of receive - measured time
    latency_p99_ms: float = 0.0


@dataclass
class ClockHealth:
    """What the clock model did for one device, as far as the log shows it."""

    drift_ppm: float | None = None  # fitted device drift (driver counter)
    latency_ms: float = 0.0  # median receive - measured time of the device's main topic
    latency_min_ms: float = 0.0
    latency_trend_ppm: float | None = None  # slope of the per-second minimum latency: residual drift
    offset_ms: float | None = None  # GNSS: stamp - receiver UTC (median)
    offset_spread_ms: float | None = None  # GNSS: p99 - p1 of that offset
    resets: int = 0


@dataclass
class GnssHealth:
    """Fix quality share and outages of a GNSS stream."""

    epochs: int = 0
    quality_share: dict[str, float] = field(default_factory=dict)
    outages: list[dict[str, Any]] = field(default_factory=list)  # start_s, seconds, reason
    outage_s: float = 0.0


@dataclass
class StreamHealth:
    """The verdict on one device's stream."""

    device: str
    kind: str
    topic: str
    verdict: str = OK
    reasons: list[str] = field(default_factory=list)
    expected_hz: float | None = None
    rate_hz: float = 0.0
    counters: dict[str, int] = field(default_factory=dict)  # the non-zero problem counters
    clock: ClockHealth = field(default_factory=ClockHealth)
    gnss: GnssHealth | None = None


def topic_health(arr: TopicArrays) -> TopicHealth:
    """Counts, rate, gaps, sequence jumps and latency of one topic."""
    n = len(arr)
    th = TopicHealth(arr.topic, arr.schema_name, n)
    if n == 0:
        return th
    pub = arr.publish_time
    order = np.sort(pub)
    th.first_ns, th.last_ns = int(order[0]), int(order[-1])
    th.stamp_backwards = int(np.count_nonzero(np.diff(pub) < 0))
    seq = arr.sequence.astype(np.int64)
    skipped = (np.diff(seq) - 1) & 0xFFFFFFFF
    jumps = (skipped > 0) & (skipped < 0x80000000)
    th.sequence_gaps, th.sequence_missing = int(jumps.sum()), int(skipped[jumps].sum())
    latency = (arr.log_time - pub) / 1e6
    th.latency_ms = round(float(np.median(latency)), 3)
    th.latency_p99_ms = round(float(np.percentile(latency, 99)), 3)
    if n < 2:
        return th
    span = (th.last_ns - th.first_ns) / 1e9
    th.rate_hz = round((n - 1) / span, 3) if span > 0 else 0.0
    rspan = (int(arr.log_time.max()) - int(arr.log_time.min())) / 1e9
    th.receive_rate_hz = round((n - 1) / rspan, 3) if rspan > 0 else 0.0
    dt = np.diff(order)
    med = float(np.median(dt))
    th.interval_ms = round(med / 1e6, 4)
    # bursts (NMEA sentences of one epoch, raw chunks) have tiny median intervals: measure
    # their gaps against the 90th percentile, the interval between bursts
    ref = float(np.percentile(dt, 90)) if med < 0.5 * span * 1e9 / (n - 1) else med
    if ref > 0:
        big = dt > GAP_FACTOR * ref
        th.gaps = int(big.sum())
        th.longest_gap_s = round(float(dt.max()) / 1e9, 3) if th.gaps else 0.0
    return th


def latency_trend_ppm(arr: TopicArrays) -> float | None:
    """Slope of the per-second minimum of receive - measured time (ppm): drift the model missed.

    None below TREND_MIN_S seconds: over a short log the latency jitter dominates the slope.
    """
    if len(arr) < 4:
        return None
    sec = (arr.publish_time - arr.publish_time.min()) // 1_000_000_000
    lat = (arr.log_time - arr.publish_time).astype(np.float64)
    keys, inv = np.unique(sec, return_inverse=True)
    if len(keys) < TREND_MIN_S:
        return None
    mins = np.full(len(keys), np.inf)
    np.minimum.at(mins, inv, lat)
    slope = np.polyfit(keys.astype(np.float64) * 1e9, mins, 1)[0]
    return round(float(slope) * 1e6, 3)


def clock_health(arr: TopicArrays | None, counters: Mapping[str, Any]) -> ClockHealth:
    """Drift from the driver, latency and its trend from the log."""
    c = ClockHealth(resets=_int(counters.get("resets")))
    drift = counters.get("clock_drift_ppm")
    c.drift_ppm = None if drift in (None, "") else float(drift)
    if arr is not None and len(arr):
        lat = (arr.log_time - arr.publish_time) / 1e6
        c.latency_ms = round(float(np.median(lat)), 3)
        c.latency_min_ms = round(float(lat.min()), 3)
        c.latency_trend_ppm = latency_trend_ppm(arr)
    return c


def gnss_health(stamps: npt.NDArray[np.int64], quality: npt.NDArray[np.int64], log_start: int) -> GnssHealth:
    """Quality share per epoch, and outages: no fix or no epoch for at least OUTAGE_S."""
    g = GnssHealth(epochs=len(stamps))
    if not len(stamps):
        return g
    order = np.argsort(stamps, kind="stable")
    t, q = stamps[order], quality[order]
    values, counts = np.unique(q, return_counts=True)
    g.quality_share = {
        QUALITY_NAMES.get(int(v), str(int(v))): round(int(k) / len(q), 4)
        for v, k in zip(values.tolist(), counts.tolist(), strict=True)
    }
    period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
    outages: list[tuple[int, int, str]] = []
    if len(t) > 1:
        dt = np.diff(t)
        for i in np.flatnonzero(dt - period >= OUTAGE_S * 1e9).tolist():
            outages.append((int(t[i]), int(dt[i] - period), "no epochs"))
    bad = q == 0
    edges = np.flatnonzero(np.diff(np.concatenate(([0], bad.astype(np.int8), [0]))))
    for a, b in zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True):
        end = t[b] if b < len(t) else t[-1] + period
        if end - t[a] >= OUTAGE_S * 1e9:
            outages.append((int(t[a]), int(end - t[a]), "no fix"))
    outages.sort()
    g.outages = [
        {"start_s": round((a - log_start) / 1e9, 3), "seconds": round(d / 1e9, 3), "reason": r} for a, d, r in outages
    ]
    g.outage_s = round(sum(d for _, d, _ in outages) / 1e9, 3)
    return g


def judge(
    s: StreamHealth,
    th: TopicHealth | None,
    counters: Mapping[str, Any],
    log_span: tuple[int, int],
    *,
    rtk: bool = False,
) -> None:
    """Set ``s.verdict`` and ``s.reasons`` from the topic's timing and the driver's counters."""
    failure = counters.get("failure")
    if th is None or th.messages == 0:
        s.verdict, s.reasons = MISSING, [f"no messages on {s.topic}"]
        if failure:
            s.reasons.append(f"driver failed: {failure}")
        return
    reasons: list[str] = []
    if failure:
        reasons.append(f"driver failed: {failure}")
    s.rate_hz = th.rate_hz
    if s.expected_hz and th.rate_hz < (1 - RATE_TOLERANCE) * s.expected_hz:
        reasons.append(f"rate {th.rate_hz:.2f} Hz < {s.expected_hz:g} Hz configured")
    if th.sequence_missing:
        reasons.append(f"{th.sequence_missing} messages missing in {th.sequence_gaps} sequence gaps")
    if th.gaps:
        reasons.append(f"{th.gaps} gaps in the measured times (longest {th.longest_gap_s:.3f} s)")
    if th.stamp_backwards:
        reasons.append(f"{th.stamp_backwards} stamps went backwards")
    for key in PROBLEM_COUNTERS:
        value = _int(counters.get(key))
        if value:
            s.counters[key] = value
            reasons.append(f"{key}={value}")
    start, end = log_span
    if (end - th.last_ns) / 1e9 > END_SLACK_S:
        reasons.append(f"ends {(end - th.last_ns) / 1e9:.1f} s before the log")
    if (th.first_ns - start) / 1e9 > END_SLACK_S:
        reasons.append(f"starts {(th.first_ns - start) / 1e9:.1f} s after the log")
    g = s.gnss
    if g is not None:
        if g.outages:
            reasons.append(f"{len(g.outages)} GNSS outages, {g.outage_s:.1f} s")
        fixed = g.quality_share.get("rtk_fixed", 0.0)
        if rtk and fixed < MIN_RTK_FIXED:
            reasons.append(f"RTK fixed {fixed:.0%} of epochs (< {MIN_RTK_FIXED:.0%})")
    s.reasons = reasons
    s.verdict = DEGRADED if reasons else OK


def _int(value: Any) -> int:
    try:
        return int(float(value))
    except (TypeError, ValueError):
        return 0
