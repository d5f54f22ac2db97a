"""The one record type that flows from every driver to the writer."""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from itertools import repeat
from operator import itemgetter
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


# Field getters for C-level passes over a batch (``map(DATA, batch)``), in Record's field order.
TOPIC, LOG_TIME, PUBLISH_TIME, DATA, SEQUENCE = (itemgetter(i) for i in range(5))


def records_of(
    topic: str, log_time: int, publish_times: Iterable[int], datas: Iterable[bytes], sequences: Iterable[int]
) -> list[Record]:
    """Records of one topic and receive time, one per payload: a frame of samples.

    Built with ``tuple.__new__`` (no Python-level ``Record.__new__`` call per sample);
    the result equals ``[Record(topic, log_time, p, d, s) for p, d, s in ...]``.
    """
    rows = zip(repeat(topic), repeat(log_time), publish_times, datas, sequences)
    return list(map(tuple.__new__, repeat(Record), rows))  # type: ignore[arg-type]
