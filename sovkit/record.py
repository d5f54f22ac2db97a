"""The one record type that flows from every driver to the writer."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple


@dataclass(frozen=True, slots=True)
class TopicSpec:
    """A topic a driver declares before its first record (``describe()``)."""

    topic: str
    schema_name: str  # e.g. "sensor_msgs/msg/Imu"
    message_encoding: str = "cdr"


class Record(NamedTuple):
    """One encoded message (an immutable named tuple: built once per sample, it must be cheap).

    ``log_time`` is the host receive time, ``publish_time`` the best estimate of when the
    sample was measured (both integer ns on the host timeline). ``sequence`` carries the
    device's own counter. ``data`` is the encoded message; the writer never parses it.
    """

    topic: str
    log_time: int
    publish_time: int
    data: bytes
    sequence: int = 0
