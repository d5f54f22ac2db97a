"""``sov info``: a health report of a log (or the parts of one session).

Per topic: counts, rates and gaps from the measured times, sequence jumps, latency. Per
device (from the log's ``sov_session`` metadata; per topic for foreign logs): the stream's
verdict (ok / degraded / missing) with its reasons, the driver's problem counters (from the
session summary, or the last ``/diagnostics`` when the log was cut short), the clock model
and, for GNSS, the fix-quality share and outages. Plus the labels. See :mod:`.health`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.acquisition.diagnostics import TOPIC as DIAG_TOPIC
from sovkit.acquisition.recorder import SESSION_METADATA, SUMMARY_METADATA
from sovkit.acquisition.session import resolve_parts
from sovkit.acquisition.summary import end_problems
from sovkit.alignment.mcap_fast import FastLog, TopicArrays, read_topics
from sovkit.errors import LogFormatError
from sovkit.schemas.registry import decoder
from sovkit.tools.health import (
    DEGRADED,
    MISSING,
    OK,
    StreamHealth,
    TopicHealth,
    clock_health,
    gnss_health,
    judge,
    topic_health,
)

LABELS_TOPIC = "/sov/labels"
PAYLOAD_TOPICS = (DIAG_TOPIC, LABELS_TOPIC, "*/quality")  # the only payloads `sov info` decodes
Paths = str | Path | Sequence[str | Path]


@dataclass
class LogInfo:
    """Everything ``sov info`` reports."""

    path: str
    size_bytes: int
    complete: bool
    truncation: str
    duration_s: float
    verdict: str = OK
    reasons: list[str] = field(default_factory=list)
    topics: list[TopicHealth] = field(default_factory=list)
    streams: list[StreamHealth] = field(default_factory=list)
    labels: list[dict[str, Any]] = field(default_factory=list)
    session: dict[str, str] = field(default_factory=dict)
    devices: dict[str, Any] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)
    drops: dict[str, int] = field(default_factory=dict)  # records the recorder's queue shed, per topic


def _parts(paths: Paths) -> list[Path]:
    """The files of ``paths``; a session manifest (``<name>.session.json``) stands for its parts."""
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    return [part for p in items for part in resolve_parts(p)]


def _join(logs: list[FastLog]) -> dict[str, TopicArrays]:
    """The topics of consecutive parts, concatenated (one part: as read)."""
    if len(logs) == 1:
        return logs[0].topics
    out: dict[str, TopicArrays] = {}
    for name in dict.fromkeys(t for log in logs for t in log.topics):
        arrs = [log.topics[name] for log in logs if name in log.topics]
        blobs = [b for a in arrs for b in (a.payloads() if a.blobs is not None or a.fixed is not None else [])]
        out[name] = TopicArrays(
            name,
            arrs[0].schema_name,
            np.concatenate([a.log_time for a in arrs]),
            np.concatenate([a.publish_time for a in arrs]),
            np.concatenate([a.sequence for a in arrs]),
            None,
            blobs or None,
        )
    return out


def _attachments(path: Path) -> list[str]:
    from mcap.reader import make_reader

    try:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:  # a cut-off log has no summary to read them from
        return []
    return [] if summary is None else [a.name for a in summary.attachment_indexes]


def _counters(logs: list[FastLog], topics: dict[str, TopicArrays]) -> dict[str, Any]:
    summary = logs[-1].metadata.get(SUMMARY_METADATA)
    if summary is not None:
        return dict(json.loads(summary.get("devices", "{}")))
    diag = topics.get(DIAG_TOPIC)
    if diag is None or not len(diag):  # cut short before the first diagnostics
        return {}
    msg = decoder("diagnostic_msgs/msg/DiagnosticArray")(diag.payloads()[-1])
    return {s.hardware_id: {kv.key: kv.value for kv in s.values} for s in msg.status}


def _drops(logs: list[FastLog], counters: dict[str, Any]) -> dict[str, int]:
    """Drops per topic: the session summary's, else the recorder's last ``/diagnostics`` values."""
    summary = logs[-1].metadata.get(SUMMARY_METADATA)
    if summary is not None and "drops" in summary:
        return {str(k): int(v) for k, v in json.loads(summary["drops"]).items()}
    rec = counters.get("recorder", {})
    return {k.removeprefix("dropped "): int(v) for k, v in rec.items() if k.startswith("dropped ")}


def _stream_specs(session: dict[str, str], topics: dict[str, TopicArrays]) -> list[tuple[str, str, str, Any]]:
    """(device, kind, main topic, device config) per device of the session; per topic without one."""
    devices = json.loads(session.get("devices", "{}")) if session else {}
    specs = []
    for name, cfg in devices.items():
        kind = str(cfg.get("kind", ""))
        if kind.startswith("tire"):
            specs.append((name, kind, f"/tire/{cfg.get('wheel')}/accel", cfg))
        elif kind == "nmea-serial":
            specs.append((name, kind, f"{cfg.get('topic_prefix', '/gnss')}/fix", cfg))
        elif kind == "camera":
            specs.append((name, kind, f"/camera/{name}/image/compressed", cfg))
    if not devices:  # a log from elsewhere: judge every topic on its timing alone
        specs = [(t, "topic", t, {}) for t in sorted(topics) if t != DIAG_TOPIC]
    return specs


def _labels(arr: TopicArrays | None, start: int) -> list[dict[str, Any]]:
    if arr is None or not len(arr):
        return []
    dec = decoder("sov_msgs/msg/Label")
    out = []
    for data in arr.payloads():
        m = dec(data)
        t = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        out.append(
            {
                "t_s": round((t - start) / 1e9, 3),
                "distance_m": m.distance_m,
                "road_type": m.road_type,
                "lighting": m.lighting,
                "text": m.text,
            }
        )
    return out


def _gnss(s: StreamHealth, topics: dict[str, TopicArrays], prefix: str, start: int) -> None:
    arr = topics.get(f"{prefix}/quality")
    if arr is None:
        return
    dec = decoder("sov_msgs/msg/GnssQuality")
    msgs = [dec(d) for d in arr.payloads()]
    q = np.array([m.quality for m in msgs], dtype=np.int64)
    s.gnss = gnss_health(arr.publish_time, q, start)
    utc = np.array([m.utc_ns for m in msgs], dtype=np.int64)
    if len(utc):
        off = (arr.publish_time - utc) / 1e6
        s.clock.offset_ms = round(float(np.median(off)), 3)
        s.clock.offset_spread_ms = round(float(np.percentile(off, 99) - np.percentile(off, 1)), 3)


def _read(path: Path) -> FastLog:
    if not path.is_file():
        raise LogFormatError(f"{path}: no such log")
    try:
        return read_topics(path, payload_topics=PAYLOAD_TOPICS)
    except LogFormatError as exc:
        raise LogFormatError(f"{path}: not a readable MCAP log ({str(exc).removeprefix(f'{path}: ')})") from exc


def log_info(paths: Paths) -> LogInfo:
    """Read a log (or the parts of a session, in order; truncated ones too) and judge it."""
    parts = _parts(paths)
    logs = [_read(p) for p in parts]
    topics = _join(logs)
    session = logs[0].metadata.get(SESSION_METADATA, {})
    health = {name: topic_health(arr) for name, arr in topics.items()}
    data = [h for n, h in health.items() if h.messages and n != DIAG_TOPIC]
    start = min((h.first_ns for h in data), default=0)
    end = max((h.last_ns for h in data), default=0)
    counters = _counters(logs, topics)
    streams = []
    for name, kind, topic, cfg in _stream_specs(session, topics):
        c = counters.get(name, {})
        s = StreamHealth(name, kind, topic, clock=clock_health(topics.get(topic), c))
        rate = cfg.get("fps") if kind == "camera" else cfg.get("rate")
        s.expected_hz = float(rate) if rate else None
        if kind == "nmea-serial":
            _gnss(s, topics, str(cfg.get("topic_prefix", "/gnss")), start)
        judge(s, health.get(topic), c, (start, end), rtk=kind == "nmea-serial")
        streams.append(s)
    complete = not logs[-1].truncated
    info = LogInfo(
        path=", ".join(str(p) for p in parts),
        size_bytes=sum(p.stat().st_size for p in parts),
        complete=complete,
        truncation="" if complete else "cut short: no data end / footer (power loss, crash or full disk)",
        duration_s=round((end - start) / 1e9, 3),
        topics=sorted(health.values(), key=lambda t: t.topic),
        streams=streams,
        labels=_labels(topics.get(LABELS_TOPIC), start),
        session=dict(session),
        devices=counters,
        attachments=[a for p in parts for a in _attachments(p)] if complete else [],
        drops=_drops(logs, counters),
    )
    verdicts = {s.verdict for s in streams}
    if not complete:
        info.reasons.append("log incomplete: " + info.truncation)
    info.reasons += [f"{s.device}: {s.verdict}" for s in streams if s.verdict != OK]
    if sum(info.drops.values()):
        info.reasons.append(f"{sum(info.drops.values())} records shed by the recorder's queue")
    info.reasons += end_problems(counters)  # records lost at stop, a stop that timed out, NTRIP failures
    info.verdict = MISSING if MISSING in verdicts else (DEGRADED if info.reasons else OK)
    return info


def format_info(info: LogInfo) -> str:
    """Human-readable report."""
    state = "complete" if info.complete else f"INCOMPLETE ({info.truncation})"
    lines = [
        f"{info.path}: {info.size_bytes / 1e6:.2f} MB, {info.duration_s:.2f} s, {state}",
        f"rig: {info.session.get('rig', '?')}  sovkit {info.session.get('sovkit_version', '?')}"
        + (f"  attachments: {', '.join(info.attachments)}" if info.attachments else ""),
        f"verdict: {info.verdict.upper()}" + (f" ({'; '.join(info.reasons)})" if info.reasons else ""),
        "",
        (
            f"{'topic':<34} {'messages':>9} {'rate Hz':>9} {'recv Hz':>9} {'dt ms':>8} {'gaps':>5} "
            f"{'seq lost':>9} {'lat ms':>7} {'dropped':>8}"
        ),
    ]
    for t in info.topics:
        lines.append(
            f"{t.topic:<34} {t.messages:>9} {t.rate_hz:>9.2f} {t.receive_rate_hz:>9.2f} {t.interval_ms:>8.2f} "
            f"{t.gaps:>5} {t.sequence_missing:>9} {t.latency_ms:>7.2f} {info.drops.get(t.topic, 0):>8}"
        )
    lines.append("")
    for s in info.streams:
        lines.append(f"{s.device} ({s.kind}, {s.topic}): {s.verdict.upper()}")
        for r in s.reasons:
            lines.append(f"    - {r}")
        c = s.clock
        clock = f"    clock: latency median {c.latency_ms:.2f} ms, min {c.latency_min_ms:.2f} ms"
        if c.latency_trend_ppm is not None:
            clock += f", trend {c.latency_trend_ppm:+.1f} ppm"
        if c.drift_ppm is not None:
            clock += f", drift {c.drift_ppm:+.2f} ppm"
        if c.offset_ms is not None:
            clock += f", stamp - UTC {c.offset_ms:+.2f} ms (spread {c.offset_spread_ms:.2f} ms)"
        lines.append(clock)
        if s.gnss is not None:
            share = ", ".join(f"{k} {v:.1%}" for k, v in s.gnss.quality_share.items())
            lines.append(f"    fix quality: {share or 'no epochs'}; outages: {len(s.gnss.outages)}")
            for o in s.gnss.outages[:10]:
                lines.append(f"      at {o['start_s']:.1f} s for {o['seconds']:.1f} s ({o['reason']})")
    if info.labels:
        lines += ["", "labels:"]
        for lab in info.labels:
            lines.append(f"  {lab['t_s']:>9.1f} s  {lab['road_type']:<12} {lab['lighting']:<8} {lab['text']}")
    if info.devices:
        lines += ["", "device counters:"]
        for name, stats in info.devices.items():
            body = ", ".join(f"{k}={v}" for k, v in stats.items())
            lines.append(f"  {name}: {body}")
    return "\n".join(lines)


def info_json(info: LogInfo) -> str:
    """JSON for scripts."""
    return json.dumps(asdict(info), indent=2)
