"""``/diagnostics`` (diagnostic_msgs/msg/DiagnosticArray) from driver counters."""

from __future__ import annotations

from collections.abc import Mapping

from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import encoder, header

TOPIC = "/diagnostics"
SCHEMA = "diagnostic_msgs/msg/DiagnosticArray"
SPEC = TopicSpec(TOPIC, SCHEMA)
OK, WARN, ERROR, STALE = 0, 1, 2, 3
PROBLEM_KEYS = (
    "crc_errors",
    "samples_lost",
    "rejected",
    "disconnects",
    "resets",
    "frames_dropped",
    "dropped",
    "crashes",
)


def level_of(stats: Mapping[str, object], previous: Mapping[str, object] | None) -> tuple[int, str]:
    """WARN when a problem counter grew since the last report or on a warning (disk), ERROR while a driver is down."""
    for key in ("failure", "stats_error"):
        if stats.get(key):
            return ERROR, str(stats[key])
    if stats.get("warning"):
        return WARN, str(stats["warning"])
    grown = [
        k
        for k in PROBLEM_KEYS
        if isinstance(stats.get(k), int) and previous is not None and stats[k] != previous.get(k, 0)
    ]
    if grown:
        return WARN, "increased: " + ", ".join(grown)
    return OK, "ok"


def diagnostics_record(
    host_ns: int,
    per_device: Mapping[str, Mapping[str, object]],
    previous: Mapping[str, Mapping[str, object]],
    sequence: int,
) -> Record:
    """One DiagnosticArray with a status per device."""
    statuses = []
    for name, stats in per_device.items():
        level, message = level_of(stats, previous.get(name))
        statuses.append(
            {
                "level": level,
                "name": f"sov: {name}",
                "message": message,
                "hardware_id": name,
                "values": [{"key": k, "value": str(v)} for k, v in stats.items()],
            }
        )
    data = encoder(SCHEMA)({"header": header(host_ns, ""), "status": statuses})
    return Record(TOPIC, host_ns, host_ns, data, sequence)
