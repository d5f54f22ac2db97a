"""``sov info``: what is in a log, per topic, plus the drivers' error counters."""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sovkit.acquisition.diagnostics import TOPIC as DIAG_TOPIC
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import SESSION_METADATA, SUMMARY_METADATA
from sovkit.schemas.registry import decoder


@dataclass
class TopicInfo:
    """Statistics of one topic."""

    topic: str
    schema: str
    messages: int = 0
    first_ns: int = 0
    last_ns: int = 0
    rate_hz: float = 0.0
    sequence_gaps: int = 0  # jumps in the MCAP sequence field
    sequence_missing: int = 0  # messages those jumps skipped


@dataclass
class LogInfo:
    """Everything ``sov info`` reports."""

    path: str
    size_bytes: int
    complete: bool
    truncation: str
    duration_s: float
    topics: list[TopicInfo] = field(default_factory=list)
    session: dict[str, str] = field(default_factory=dict)
    devices: dict[str, Any] = field(default_factory=dict)
    attachments: list[str] = field(default_factory=list)


def log_info(path: str | Path) -> LogInfo:
    """Read a whole log (truncated ones too) and summarise it."""
    reader = LogReader(path)
    topics: dict[int, TopicInfo] = {}
    last_seq: dict[int, int] = {}
    last_diag: bytes | None = None
    for ch, msg in reader.messages():
        info = topics.get(ch.id)
        if info is None:
            info = topics[ch.id] = TopicInfo(ch.topic, reader.contents.schema_name(ch.id), first_ns=msg.log_time)
        info.messages += 1
        info.first_ns = min(info.first_ns, msg.log_time)
        info.last_ns = max(info.last_ns, msg.log_time)
        prev = last_seq.get(ch.id)
        if prev is not None and ch.topic != DIAG_TOPIC:
            skipped = (msg.sequence - prev - 1) & 0xFFFFFFFF
            if 0 < skipped < 0x80000000:
                info.sequence_gaps += 1
                info.sequence_missing += skipped
        last_seq[ch.id] = msg.sequence
        if ch.topic == DIAG_TOPIC:
            last_diag = msg.data
    c = reader.contents
    for info in topics.values():
        span = (info.last_ns - info.first_ns) / 1e9
        info.rate_hz = round((info.messages - 1) / span, 3) if span > 0 else 0.0
    devices: dict[str, Any] = {}
    if SUMMARY_METADATA in c.metadata:
        devices = json.loads(c.metadata[SUMMARY_METADATA].get("devices", "{}"))
    elif last_diag is not None:  # cut short: the last diagnostics carry the counters
        diag = decoder("diagnostic_msgs/msg/DiagnosticArray")(last_diag)
        devices = {s.hardware_id: {kv.key: kv.value for kv in s.values} for s in diag.status}
    starts = [t.first_ns for t in topics.values()]
    ends = [t.last_ns for t in topics.values()]
    return LogInfo(
        path=str(path),
        size_bytes=Path(path).stat().st_size,
        complete=c.has_footer and not c.truncated,
        truncation=c.truncation,
        duration_s=round((max(ends) - min(starts)) / 1e9, 3) if starts else 0.0,
        topics=sorted(topics.values(), key=lambda t: t.topic),
        session=c.metadata.get(SESSION_METADATA, {}),
        devices=devices,
        attachments=[a.name for a in c.attachments],
    )


def format_info(info: LogInfo) -> str:
    """Human-readable table."""
    state = "complete" if info.complete else f"INCOMPLETE ({info.truncation or 'no summary'})"
    lines = [
        f"{info.path}: {info.size_bytes / 1e6:.2f} MB, {info.duration_s:.2f} s, {state}",
        f"rig: {info.session.get('rig', '?')}  sovkit {info.session.get('sovkit_version', '?')}"
        + (f"  attachments: {', '.join(info.attachments)}" if info.attachments else ""),
        "",
        f"{'topic':<34} {'schema':<44} {'messages':>9} {'rate Hz':>9} {'seq gaps':>9}",
    ]
    for t in info.topics:
        gaps = f"{t.sequence_gaps}/{t.sequence_missing}" if t.sequence_gaps else "0"
        lines.append(f"{t.topic:<34} {t.schema:<44} {t.messages:>9} {t.rate_hz:>9.2f} {gaps:>9}")
    if info.devices:
        lines += ["", "device counters:"]
        for name, stats in info.devices.items():
            body = ", ".join(f"{k}={v}" for k, v in stats.items())
            lines.append(f"  {name}: {body}")
    return "\n".join(lines)


def info_json(info: LogInfo) -> str:
    """JSON for scripts."""
    return json.dumps(asdict(info), indent=2)
