"""Records (as the recorder writes them, or as a log replays them) -> a :class:`StreamingAligner`.

Decodes the same fields as :func:`sovkit.alignment.streams.load_streams` from each batch:
tactile header stamps and accelerations, GNSS velocity stamps and components, the
``/gnss/quality`` fix (at its publish time), labels, and camera frame publish times.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sovkit.alignment.streaming import StreamingAligner
from sovkit.alignment.streams import quality_of
from sovkit.record import Record
from sovkit.schemas.cdr_layout import cdr_dtype, stamp_ns
from sovkit.schemas.registry import decoder

IMU = "sensor_msgs/msg/Imu"
TWIST = "geometry_msgs/msg/TwistWithCovarianceStamped"


def _fixed(schema: str, payloads: list[bytes]) -> np.ndarray:
    return np.frombuffer(b"".join(payloads), dtype=cdr_dtype(schema, payloads[0]))


class RecordFeed:
    """Routes the records of one wheel, one camera and the GNSS into ``aligner``."""

    def __init__(self, aligner: StreamingAligner, wheel: str, camera: str) -> None:
        self.aligner = aligner
        self.tactile_topic = f"/tire/{wheel}/accel"
        self.camera_topic = f"/camera/{camera}/image/compressed"
        self._label = decoder("sov_msgs/msg/Label")

    def feed(self, records: Sequence[Record]) -> list[tuple[int, Record]]:
        """Add a batch; returns the camera frames in it as (frame number, record)."""
        tac: list[bytes] = []
        vel: list[bytes] = []
        q_t: list[int] = []
        q: list[int] = []
        frames: list[tuple[int, Record]] = []
        a = self.aligner
        for r in records:
            if r.topic == self.tactile_topic:
                tac.append(r.data)
            elif r.topic == "/gnss/velocity":
                vel.append(r.data)
            elif r.topic == "/gnss/quality":
                q_t.append(r.publish_time)
                q.append(quality_of(r.data))
            elif r.topic == self.camera_topic:
                frames.append((a.add_frame(r.publish_time), r))
            elif r.topic == "/sov/labels":
                m = self._label(r.data)
                a.add_label(m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m.road_type, m.lighting)
        if tac:
            arr = _fixed(IMU, tac)
            t = stamp_ns(arr)
            acc = np.stack([arr[f"linear_acceleration.{c}"] for c in "xyz"], axis=1).astype(np.float64)
            order = np.argsort(t, kind="stable")
            a.add_tactile(t[order], acc[order])
        if vel:
            arr = _fixed(TWIST, vel)
            a.add_speed(stamp_ns(arr), arr["twist.twist.linear.x"], arr["twist.twist.linear.y"])
        if q_t:
            a.add_quality(np.asarray(q_t, np.int64), np.asarray(q, np.int64))
        return frames
