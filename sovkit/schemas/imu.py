"""Precompiled CDR codec for ``sensor_msgs/msg/Imu``, vectorised with numpy.

An Imu message with a fixed ``frame_id`` has a fixed layout, so a whole frame of samples is
packed into one numpy structured array and cut into messages: about 20x faster than the
generic serializer, and byte-identical to it (tested against mcap-ros2-support).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

SCHEMA = "sensor_msgs/msg/Imu"
CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: CDR, little-endian
NOT_PROVIDED = (-1.0, 0, 0, 0, 0, 0, 0, 0, 0)  # ROS convention: element 0 = -1


def imu_dtype(frame_id: str) -> np.dtype[np.void]:
    """Structured dtype of one encoded Imu message with this ``frame_id``."""
    fid = len(frame_id.encode()) + 1  # CDR strings carry their NUL
    head = 4 + 12 + fid  # encapsulation + sec, nanosec, strlen + text
    pad = (-(head - 4)) % 8  # float64 aligns to 8 relative to the CDR body
    return np.dtype(
        [
            ("encap", "V4"),
            ("sec", "<i4"),
            ("nanosec", "<u4"),
            ("strlen", "<u4"),
            ("frame_id", f"S{fid}"),
            ("pad", f"V{pad}") if pad else ("pad", "V0"),
            ("orientation", "<f8", (4,)),
            ("orientation_covariance", "<f8", (9,)),
            ("angular_velocity", "<f8", (3,)),
            ("angular_velocity_covariance", "<f8", (9,)),
            ("linear_acceleration", "<f8", (3,)),
            ("linear_acceleration_covariance", "<f8", (9,)),
        ],
        align=False,
    )


class ImuCodec:
    """Encode and decode Imu messages that carry only linear acceleration."""

    def __init__(self, frame_id: str, accel_variance: Sequence[float] = (0.0, 0.0, 0.0)) -> None:
        self.frame_id = frame_id
        self.dtype = imu_dtype(frame_id)
        self.size = self.dtype.itemsize
        template = np.zeros(1, dtype=self.dtype)
        template["encap"] = np.frombuffer(CDR_LE, dtype="V4")[0]
        template["strlen"] = len(frame_id.encode()) + 1
        template["frame_id"] = frame_id.encode()
        template["orientation"] = (0.0, 0.0, 0.0, 1.0)
        template["orientation_covariance"] = NOT_PROVIDED
        template["angular_velocity_covariance"] = NOT_PROVIDED
        cov = np.zeros(9)
        cov[[0, 4, 8]] = accel_variance
        template["linear_acceleration_covariance"] = cov
        self._template = template
        self._work = np.repeat(template, 64)  # ready messages; encode fills in three fields
        self._slices: list[slice] = []

    def encode(self, stamps_ns: npt.NDArray[np.int64], accel: npt.NDArray[np.float64]) -> list[bytes]:
        """One CDR message per row of ``accel`` [n, 3] (m/s²), stamped ``stamps_ns`` [n]."""
        n = len(stamps_ns)
        if len(self._work) < n:
            self._work = np.repeat(self._template, max(n, 2 * len(self._work)))
        arr = self._work[:n]  # only sec, nanosec and linear_acceleration ever change
        sec, nanosec = np.divmod(stamps_ns, 1_000_000_000)
        arr["sec"] = sec
        arr["nanosec"] = nanosec
        arr["linear_acceleration"] = accel
        return list(map(arr.tobytes().__getitem__, self._cuts(n)))

    def _cuts(self, n: int) -> list[slice]:
        """Slices of ``n`` messages in one buffer (kept for the last ``n``)."""
        if len(self._slices) != n:
            size = self.size
            self._slices = [slice(i, i + size) for i in range(0, n * size, size)]
        return self._slices

    def decode(self, messages: Sequence[bytes] | bytes) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.float64]]:
        """Stamps [n] (ns) and linear accelerations [n, 3] of messages of this layout."""
        buf = messages if isinstance(messages, bytes) else b"".join(messages)
        arr = np.frombuffer(buf, dtype=self.dtype)
        stamps = arr["sec"].astype(np.int64) * 1_000_000_000 + arr["nanosec"]
        return stamps, arr["linear_acceleration"].copy()
