"""The end of a drive: per-topic counts, drops, problems, and one verdict with its exit code.

Verdicts: ``complete`` (0) when nothing was lost and no device reported a problem;
``degraded`` (3) when every received record is in the log but a device had gaps, CRC or
checksum errors, reconnects or a failure, a driver thread did not stop in time
(``stop_timed_out``), NTRIP corrections failed (``ntrip_errors``, ``ntrip_bytes_dropped``), or
the drive was ended early by the disk guard; ``lost data`` (4) when the recorder itself lost
something it had received (records shed from a full queue, records a driver handed over after
the final drain: ``records_lost_at_stop``, a write error).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

COMPLETE, DEGRADED, LOST = "complete", "degraded", "lost data"
EXIT_CODES = {COMPLETE: 0, DEGRADED: 3, LOST: 4}
PROBLEMS = (
    "samples_lost",
    "frames_lost",
    "gaps",
    "crc_errors",
    "checksum_errors",
    "rejected",
    "disconnects",
    "reconnects",
    "resets",
    "frames_dropped",
    "decode_errors",
    "bad_dlc",
    "restarts",
)
END_PROBLEMS = ("stop_timed_out", "ntrip_errors", "ntrip_bytes_dropped")  # degraded; `sov info` shows them too
LOST_AT_STOP = "records_lost_at_stop"  # lost data


def _int(v: Any) -> int:
    try:
        return int(v)
    except (TypeError, ValueError):
        return 0


@dataclass
class DriveSummary:
    """What the terminal shows at the end and what decides the exit code."""

    topics: dict[str, int]
    drops: dict[str, int]
    devices: dict[str, dict[str, Any]]
    stopped_by: str
    error: str = ""
    reasons: list[str] = field(default_factory=list)
    verdict: str = COMPLETE

    def __post_init__(self) -> None:
        lost = sum(self.drops.values())
        if self.error:
            self.reasons.append(self.error)
        if lost:
            self.reasons.append(f"{lost} records shed by the writer queue")
        lost_at_stop = sum(_int(s.get(LOST_AT_STOP)) for s in self.devices.values())
        for name, stats in self.devices.items():
            problems = [f"{k} {stats[k]}" for k in (*PROBLEMS, *END_PROBLEMS, LOST_AT_STOP) if _int(stats.get(k))]
            if stats.get("failure"):
                problems.append(f"failure: {stats['failure']}")
            if problems:
                self.reasons.append(f"{name}: {', '.join(problems)}")
        if self.error or lost or lost_at_stop:
            self.verdict = LOST
        elif self.reasons or self.stopped_by == "disk guard":
            self.verdict = DEGRADED
            if self.stopped_by == "disk guard":
                self.reasons.append("ended early by the disk guard")

    @property
    def exit_code(self) -> int:
        """0 complete, 3 degraded, 4 lost data."""
        return EXIT_CODES[self.verdict]

    def format(self, topic_problems: Mapping[str, Mapping[str, int]] | None = None) -> str:
        """The per-topic table and the verdict line."""
        tp = topic_problems or {}
        lines = [f"{'topic':<36} {'messages':>9} {'dropped':>8} {'gaps':>6} {'errors':>7}"]
        for topic in sorted(set(self.topics) | set(self.drops)):
            p = tp.get(topic, {})
            lines.append(
                f"{topic:<36} {self.topics.get(topic, 0):>9} {self.drops.get(topic, 0):>8} "
                f"{p.get('gaps', 0):>6} {p.get('errors', 0):>7}"
            )
        lines.append(f"verdict: {self.verdict.upper()}" + (f" ({'; '.join(self.reasons)})" if self.reasons else ""))
        return "\n".join(lines)


def end_problems(devices: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """``<device>: <counter>=<n>`` for the stop and NTRIP counters (and loss at stop) of each device."""
    out = []
    for name, stats in devices.items():
        found = [f"{k}={stats[k]}" for k in (LOST_AT_STOP, *END_PROBLEMS) if _int(stats.get(k))]
        if found:
            out.append(f"{name}: {', '.join(found)}")
    return out


def topic_problems(devices: Mapping[str, Mapping[str, Any]], topics_of: Mapping[str, str]) -> dict[str, dict[str, int]]:
    """Gaps and errors of each device, shown on its main topic (``topics_of``: device -> topic)."""
    out: dict[str, dict[str, int]] = {}
    for name, topic in topics_of.items():
        s = devices.get(name, {})
        out[topic] = {
            "gaps": _int(s.get("gaps")) + _int(s.get("frames_dropped")),
            "errors": sum(_int(s.get(k)) for k in ("crc_errors", "checksum_errors", "decode_errors", "rejected")),
        }
    return out
