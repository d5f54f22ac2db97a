"""``/sov/labels`` records (sov_msgs/msg/Label): road type and lighting from a time on, event markers."""

from __future__ import annotations

from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import encoder, header

TOPIC = "/sov/labels"
SCHEMA = "sov_msgs/msg/Label"
SPEC = TopicSpec(TOPIC, SCHEMA)


def label_record(host_ns: int, road_type: str, lighting: str, text: str = "", sequence: int = 0) -> Record:
    """A label that holds from ``host_ns`` until the next one (``text``: an event marker or a note)."""
    data = encoder(SCHEMA)(
        {
            "header": header(host_ns, "sov"),
            "distance_m": -1.0,
            "road_type": road_type,
            "lighting": lighting,
            "text": text,
        }
    )
    return Record(TOPIC, host_ns, host_ns, data, sequence)
