"""The session metadata records of a log: ``sov_session`` at the start, ``sov_session_summary`` at the end."""

from __future__ import annotations

import json
import platform
from typing import Any

from sovkit import __version__
from sovkit.acquisition.config import RigConfig
from sovkit.configtools import to_dict
from sovkit.timebase import HOST

SUMMARY_METADATA = "sov_session_summary"
SESSION_METADATA = "sov_session"


def session_metadata(rig: RigConfig, start: int) -> dict[str, str]:
    """The ``sov_session`` metadata of a log of ``rig`` started at ``start`` (also used by `sov simulate`)."""
    return {
        "rig": rig.rig,
        "vehicle": rig.vehicle,
        "operator": rig.operator,
        "notes": rig.notes,
        "start_ns": str(start),
        "timebase": "realtime anchored once, advanced by CLOCK_MONOTONIC",
        "timebase_anchor_realtime_ns": str(HOST.anchor_realtime_ns),
        "timebase_anchor_monotonic_ns": str(HOST.anchor_monotonic_ns),
        "host": platform.node(),
        "sovkit_version": __version__,
        "devices": json.dumps({n: to_dict(c) for n, c in rig.devices.items()}),
        "geometry": json.dumps(to_dict(rig.geometry)),
        "labels": json.dumps(to_dict(rig.labels)),
    }


def summary_metadata(
    start: int,
    end: int,
    stopped_by: str,
    stats: dict[str, dict[str, Any]],
    drops: dict[str, int] | None = None,
) -> dict[str, str]:
    """The ``sov_session_summary`` metadata: span, why it stopped, final counters, drops per topic."""
    return {
        "start_ns": str(start),
        "end_ns": str(end),
        "stopped_by": stopped_by,
        "devices": json.dumps(stats),
        "drops": json.dumps(drops or {}),
    }
