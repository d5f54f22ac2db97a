"""From captured JPEG frames to records: image, camera_info, exposure; drops counted.

Every camera backend and the simulator's ``sov simulate`` go through :class:`CameraRecords`,
so recorded and simulated logs carry the same topics and the same counters. A frame is
passed through as the bytes the camera produced; the MCAP ``sequence`` is the camera's
frame number, so a dropped frame is a visible gap in any MCAP tool.
"""

from __future__ import annotations

import logging

from sovkit.drivers.camera.calibration import CameraCalibration, uncalibrated
from sovkit.drivers.camera.codec import (
    EXPOSURE_SCHEMA,
    IMAGE_SCHEMA,
    INFO_SCHEMA,
    CompressedImageCodec,
    StampedTemplateCodec,
    exposure_message,
)
from sovkit.record import Record, TopicSpec

log = logging.getLogger(__name__)
EXPOSURE_KEYS = frozenset({"exposure_us", "gain", "gain_unit", "white_balance_k", "lens_position"})
LONG_INTERVAL = 1.5  # an interval above this many frame periods means frames were lost


def is_jpeg(data: bytes) -> bool:
    """A complete JPEG starts with SOI and has EOI at its end (cameras may pad a few bytes)."""
    return data[:2] == b"\xff\xd8" and b"\xff\xd9" in data[-32:]


class CameraRecords:
    """Encode one camera's frames; count gaps, long intervals and rejected frames.

    ``name`` is the rig's device name: topics are ``/camera/<name>/image/compressed``,
    ``/camera/<name>/camera_info`` and (with ``exposure=True``) ``/camera/<name>/exposure``.
    """

    def __init__(
        self,
        name: str,
        width: int,
        height: int,
        fps: float,
        *,
        frame_id: str | None = None,
        calibration: CameraCalibration | None = None,
        exposure: bool = False,
    ) -> None:
        self.name = name
        self.width, self.height, self.fps = width, height, fps
        self.period_ns = round(1e9 / fps)
        self.frame_id = frame_id or f"camera_{name.replace('/', '_')}"
        self.image_topic = f"/camera/{name}/image/compressed"
        self.info_topic = f"/camera/{name}/camera_info"
        self.exposure_topic = f"/camera/{name}/exposure" if exposure else ""
        self.codec = CompressedImageCodec(self.frame_id, "jpeg")
        self.calibration = uncalibrated(width, height)
        self._info = StampedTemplateCodec(INFO_SCHEMA, self.calibration.message(self.frame_id))
        if calibration is not None:
            self.set_calibration(calibration)
        self._last_seq: int | None = None
        self._last_stamp: int | None = None
        self.frames = 0  # frames recorded
        self.frames_dropped = 0  # frames missing from the log (gaps + long intervals + rejected)
        self.sequence_gaps = 0  # events: the sequence jumped
        self.long_intervals = 0  # events: contiguous sequence but > 1.5 periods between stamps
        self.rejected = 0  # frames that were not a complete JPEG (not recorded)
        self.stamp_backwards = 0  # a stamp not after the previous one (clock reset)
        self.bytes = 0
        self.drop_log: list[tuple[int, int]] = []  # (stamp ns, frames lost), first 1000

    def set_calibration(self, calibration: CameraCalibration) -> None:
        """Use this calibration for ``camera_info`` from the next frame on."""
        if (calibration.width, calibration.height) != (self.width, self.height):
            raise ValueError(
                f"calibration {calibration.width}x{calibration.height} does not match "
                f"the {self.width}x{self.height} images of {self.name}"
            )
        self.calibration = calibration
        self._info = StampedTemplateCodec(INFO_SCHEMA, calibration.message(self.frame_id))

    def describe(self) -> list[TopicSpec]:
        """Image and camera_info topics (plus exposure when the backend reports it)."""
        specs = [TopicSpec(self.image_topic, IMAGE_SCHEMA), TopicSpec(self.info_topic, INFO_SCHEMA)]
        if self.exposure_topic:
            specs.append(TopicSpec(self.exposure_topic, EXPOSURE_SCHEMA))
        return specs

    def frame(self, jpeg: bytes, sequence: int, stamp_ns: int, log_ns: int, **extra: float | int | str) -> list[Record]:
        """Records of one frame: ``stamp_ns`` = capture time, ``log_ns`` = host receive time."""
        unknown = set(extra) - EXPOSURE_KEYS
        if unknown:
            raise TypeError(f"unknown frame fields {sorted(unknown)}; allowed: {sorted(EXPOSURE_KEYS)}")
        if not is_jpeg(jpeg):
            self.rejected += 1
            if self.rejected <= 10 or self.rejected % 1000 == 0:
                log.warning(
                    "%s: frame %d is not a complete JPEG (%d bytes); rejected (%d so far)",
                    self.name,
                    sequence,
                    len(jpeg),
                    self.rejected,
                )
            return []
        self._count_drops(sequence, stamp_ns)
        seq = sequence & 0xFFFFFFFF
        out = [
            Record(self.image_topic, log_ns, stamp_ns, self.codec.encode(stamp_ns, jpeg), seq),
            Record(self.info_topic, log_ns, stamp_ns, self._info.encode(stamp_ns), seq),
        ]
        if self.exposure_topic and extra:
            data = exposure_message(stamp_ns, self.frame_id, **extra)  # type: ignore[arg-type]
            out.append(Record(self.exposure_topic, log_ns, stamp_ns, data, seq))
        self.frames += 1
        self.bytes += len(jpeg)
        return out

    def _count_drops(self, sequence: int, stamp_ns: int) -> None:
        last_seq, last_stamp = self._last_seq, self._last_stamp
        self._last_seq, self._last_stamp = sequence, stamp_ns
        if last_seq is None or last_stamp is None:
            return
        lost = 0
        if sequence - last_seq > 1:
            lost = sequence - last_seq - 1
            self.sequence_gaps += 1
        elif stamp_ns - last_stamp > LONG_INTERVAL * self.period_ns:
            lost = max(1, round((stamp_ns - last_stamp) / self.period_ns) - 1)
            self.long_intervals += 1
        if stamp_ns <= last_stamp:
            self.stamp_backwards += 1
        if lost:
            self.frames_dropped += lost
            if len(self.drop_log) < 1000:
                self.drop_log.append((stamp_ns, lost))

    def stats(self) -> dict[str, float | int | str]:
        """Counters for diagnostics and the session summary."""
        return {
            "frames": self.frames,
            "frames_dropped": self.frames_dropped,
            "sequence_gaps": self.sequence_gaps,
            "long_intervals": self.long_intervals,
            "rejected": self.rejected,
            "stamp_backwards": self.stamp_backwards,
            "mbytes": round(self.bytes / 1e6, 3),
            "calibration": self.calibration.source,
        }
