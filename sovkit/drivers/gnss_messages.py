"""GNSS solution -> ROS 2 messages: NavSatFix, TwistWithCovarianceStamped, GnssQuality, Sentence.

The per-epoch messages go through the generic encoder (a few per second); every NMEA
sentence goes through :class:`SentenceCodec`, a precompiled struct layout that is
byte-identical to the generic encoder (tested).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Any

from sovkit.drivers.gnss_epoch import GnssSolution
from sovkit.schemas.registry import header

FIX_SCHEMA = "sensor_msgs/msg/NavSatFix"
VELOCITY_SCHEMA = "geometry_msgs/msg/TwistWithCovarianceStamped"
QUALITY_SCHEMA = "sov_msgs/msg/GnssQuality"
SENTENCE_SCHEMA = "nmea_msgs/msg/Sentence"

STATUS_NO_FIX, STATUS_FIX, STATUS_SBAS_FIX, STATUS_GBAS_FIX = -1, 0, 1, 2
COV_UNKNOWN, COV_APPROXIMATED, COV_DIAGONAL_KNOWN = 0, 1, 2
# GGA quality -> NavSatStatus: DGPS/SBAS is satellite-based, RTK ground-based augmentation
STATUS_OF_QUALITY = {0: -1, 1: 0, 2: 1, 3: 0, 4: 2, 5: 2, 6: 0, 7: -1, 8: 0, 9: 1}
NOT_MEASURED = 1e6  # variance (m²/s², rad²/s²) of twist components NMEA does not report


@dataclass(frozen=True)
class UereConfig:
    """User-equivalent range error (m, 1-sigma) per fix type: sigma_h = HDOP x UERE when no GST."""

    standalone: float = 4.0  # quality 1 (GPS), 3 (PPS), 6 (dead reckoning), 8 (simulation)
    dgps: float = 1.0  # quality 2 (DGPS / SBAS)
    rtk_float: float = 0.3  # quality 5
    rtk_fixed: float = 0.02  # quality 4

    def __post_init__(self) -> None:
        for name in ("standalone", "dgps", "rtk_float", "rtk_fixed"):
            if not getattr(self, name) > 0:
                raise ValueError(f"uere.{name}: expected a positive number of metres")

    def of(self, quality: int) -> float:
        """UERE of a GGA quality code."""
        return {2: self.dgps, 9: self.dgps, 4: self.rtk_fixed, 5: self.rtk_float}.get(quality, self.standalone)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def position_covariance(sol: GnssSolution, uere: UereConfig) -> tuple[list[float], int]:
    """ENU covariance and its type: from GST, else HDOP x UERE, else unknown."""
    if not sol.valid:
        return [0.0] * 9, COV_UNKNOWN
    if _finite(sol.std_lat, sol.std_lon):
        up = sol.std_alt if math.isfinite(sol.std_alt) else 2.0 * max(sol.std_lat, sol.std_lon)
        kind = COV_DIAGONAL_KNOWN if math.isfinite(sol.std_alt) else COV_APPROXIMATED
        return [sol.std_lon**2, 0.0, 0.0, 0.0, sol.std_lat**2, 0.0, 0.0, 0.0, up**2], kind
    if math.isfinite(sol.hdop):
        e = uere.of(sol.quality)
        h = sol.hdop * e
        v = sol.vdop * e if math.isfinite(sol.vdop) else 2.0 * h
        return [h * h, 0.0, 0.0, 0.0, h * h, 0.0, 0.0, 0.0, v * v], COV_APPROXIMATED
    return [0.0] * 9, COV_UNKNOWN


def fix_message(sol: GnssSolution, stamp_ns: int, frame_id: str, uere: UereConfig) -> dict[str, Any]:
    """``sensor_msgs/NavSatFix``; altitude above the ellipsoid (NaN without geoid separation)."""
    cov, cov_type = position_covariance(sol, uere)
    valid = sol.valid
    status = STATUS_OF_QUALITY.get(sol.quality, STATUS_FIX) if valid else STATUS_NO_FIX
    alt = sol.alt_msl + sol.geoid_sep if valid else math.nan
    return {
        "header": header(stamp_ns, frame_id),
        "status": {"status": status, "service": sol.service},
        "latitude": sol.lat if valid else math.nan,
        "longitude": sol.lon if valid else math.nan,
        "altitude": alt,
        "position_covariance": cov,
        "position_covariance_type": cov_type,
    }


def velocity_message(sol: GnssSolution, stamp_ns: int, frame_id: str, speed_std: float | None) -> dict[str, Any] | None:
    """ENU twist (x east, y north) from speed and course; None without a usable velocity."""
    v, course = sol.speed_mps, sol.course_deg
    if not math.isfinite(v):
        return None
    if math.isfinite(course):
        c = math.radians(course)
        east, north = v * math.sin(c), v * math.cos(c)
    elif v == 0.0:
        east = north = 0.0
    else:
        return None  # moving, direction unknown: the speed is still in /gnss/quality
    cov = [0.0] * 36
    if speed_std is None:
        cov[0] = -1.0  # not provided (NMEA reports no velocity accuracy)
    else:
        cov[0] = cov[7] = speed_std**2
        for i in (14, 21, 28, 35):
            cov[i] = NOT_MEASURED
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    return {
        "header": header(stamp_ns, frame_id),
        "twist": {"twist": {"linear": {"x": east, "y": north, "z": 0.0}, "angular": zero}, "covariance": cov},
    }


def quality_message(
    sol: GnssSolution, stamp_ns: int, frame_id: str, *, utc_ns: int, date_source: str, missed: int
) -> dict[str, Any]:
    """``sov_msgs/GnssQuality`` of one epoch."""
    return {
        "header": header(stamp_ns, frame_id),
        "quality": sol.quality,
        "quality_source": sol.quality_source,
        "utc_ns": utc_ns,
        "date_source": date_source,
        "satellites": min(sol.satellites, 0xFFFF),
        "hdop": sol.hdop,
        "pdop": sol.pdop,
        "vdop": sol.vdop,
        "fix_mode": sol.fix_mode,
        "age_of_corrections_s": sol.age_s,
        "station_id": sol.station,
        "altitude_msl_m": sol.alt_msl if sol.valid else math.nan,
        "geoid_separation_m": sol.geoid_sep,
        "std_lat_m": sol.std_lat,
        "std_lon_m": sol.std_lon,
        "std_alt_m": sol.std_alt,
        "speed_mps": sol.speed_mps,
        "course_deg": sol.course_deg,
        "mode_indicator": sol.mode,
        "talkers": ",".join(sol.talkers),
        "sentences": min(sol.sentences, 0xFFFF),
        "epochs_missed": min(missed, 0xFFFF),
    }


class SentenceCodec:
    """``nmea_msgs/Sentence`` with a fixed ``frame_id``, packed with struct."""

    def __init__(self, frame_id: str) -> None:
        fid = frame_id.encode() + b"\0"
        body = 12 + len(fid)  # sec, nanosec, strlen, text (offsets in the CDR body)
        pad = (-body) % 4
        self._head = struct.Struct(f"<4siII{len(fid)}s{pad}xI")
        self._fid = fid

    def encode(self, stamp_ns: int, sentence: str) -> bytes:
        """One message; ``sentence`` is ASCII text without the line end."""
        text = sentence.encode() + b"\0"
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return self._head.pack(b"\x00\x01\x00\x00", sec, nsec, len(self._fid), self._fid, len(text)) + text

    def decode(self, message: bytes) -> tuple[int, str]:
        """(stamp ns, sentence) of one message."""
        _, sec, nsec, _, _, n = self._head.unpack_from(message)
        start = self._head.size
        return sec * 1_000_000_000 + nsec, message[start : start + n - 1].decode()
