"""GNSS solution -> ROS 2 messages: NavSatFix, TwistWithCovarianceStamped, GnssQuality, Sentence.

Messages are built as dicts (the generic encoder's input) and packed with precompiled
struct layouts (one per tuple of string lengths), byte-identical to mcap-ros2-support's
generic encoder (tested) and several times faster.
"""

from __future__ import annotations

import functools
import math
import struct
from dataclasses import dataclass
from typing import Any

from sovkit.drivers.gnss.epoch import GnssSolution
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


F32_MAX = 3.4028234663852886e38


def f32(value: float) -> float:
    """A float32 field's value (a receiver's absurd number becomes +-inf rather than an error)."""
    return value if not abs(value) > F32_MAX else math.copysign(math.inf, value)


def u(value: int, bits: int) -> int:
    """An unsigned field's value, clipped to its range."""
    return max(0, min(value, (1 << bits) - 1))


def quality_message(
    sol: GnssSolution, stamp_ns: int, frame_id: str, *, utc_ns: int, date_source: str, missed: int
) -> dict[str, Any]:
    """``sov_msgs/GnssQuality`` of one epoch."""
    return {
        "header": header(stamp_ns, frame_id),
        "quality": u(sol.quality, 8),
        "quality_source": sol.quality_source,
        "utc_ns": utc_ns,
        "date_source": date_source,
        "satellites": u(sol.satellites, 16),
        "hdop": f32(sol.hdop),
        "pdop": f32(sol.pdop),
        "vdop": f32(sol.vdop),
        "fix_mode": u(sol.fix_mode, 8),
        "age_of_corrections_s": f32(sol.age_s),
        "station_id": sol.station,
        "altitude_msl_m": sol.alt_msl if sol.valid else math.nan,
        "geoid_separation_m": sol.geoid_sep,
        "std_lat_m": f32(sol.std_lat),
        "std_lon_m": f32(sol.std_lon),
        "std_alt_m": f32(sol.std_alt),
        "speed_mps": sol.speed_mps,
        "course_deg": sol.course_deg,
        "mode_indicator": sol.mode,
        "talkers": ",".join(sol.talkers),
        "sentences": u(sol.sentences, 16),
        "epochs_missed": u(missed, 16),
    }


# precompiled CDR (XCDR1, little endian) ---------------------------------------------------
# A message's layout is fixed once its string lengths are known: one struct per length tuple.

CDR_LE = b"\x00\x01\x00\x00"
_SIZE = {"b": 1, "B": 1, "H": 2, "i": 4, "I": 4, "q": 8, "f": 4, "d": 8}
HEADER = ("i", "I", "s")
FIX_LAYOUT = (*HEADER, "b", "H", "d", "d", "d", "9d", "B")
VELOCITY_LAYOUT = (*HEADER, "3d", "3d", "36d")
QUALITY_LAYOUT = (
    *HEADER,
    "B",
    "s",
    "q",
    "s",
    "H",
    "f",
    "f",
    "f",
    "B",
    "f",
    "s",
    "d",
    "d",
    "f",
    "f",
    "f",
    "d",
    "d",
    "s",
    "s",
    "H",
    "H",
)


@functools.lru_cache(maxsize=512)
def cdr_struct(layout: tuple[str, ...], string_sizes: tuple[int, ...]) -> struct.Struct:
    """struct for a field layout (``"d"``, ``"9d"``, ``"s"`` = string) with these string sizes (incl. NUL)."""
    fmt, off, sizes = ["<4s"], 0, iter(string_sizes)
    for kind in layout:
        if kind == "s":
            n = next(sizes)
            pad = (-off) % 4
            fmt.append(f"{pad}xI{n}s" if pad else f"I{n}s")
            off += pad + 4 + n
            continue
        count, code = (int(kind[:-1]), kind[-1]) if len(kind) > 1 else (1, kind)
        size = _SIZE[code]
        pad = (-off) % size
        fmt.append(f"{pad}x{count}{code}" if pad else f"{count}{code}")
        off += pad + size * count
    return struct.Struct("".join(fmt))


def _text(value: str) -> tuple[int, bytes]:
    data = value.encode() + b"\0"
    return len(data), data


def encode_fix(m: dict[str, Any]) -> bytes:
    """CDR of a ``fix_message`` dict (byte-identical to the generic encoder)."""
    h, st = m["header"], m["status"]
    n, fid = _text(h["frame_id"])
    return cdr_struct(FIX_LAYOUT, (n,)).pack(
        CDR_LE,
        h["stamp"]["sec"],
        h["stamp"]["nanosec"],
        n,
        fid,
        st["status"],
        st["service"],
        m["latitude"],
        m["longitude"],
        m["altitude"],
        *m["position_covariance"],
        m["position_covariance_type"],
    )


def encode_velocity(m: dict[str, Any]) -> bytes:
    """CDR of a ``velocity_message`` dict."""
    h, tw = m["header"], m["twist"]
    lin, ang = tw["twist"]["linear"], tw["twist"]["angular"]
    n, fid = _text(h["frame_id"])
    return cdr_struct(VELOCITY_LAYOUT, (n,)).pack(
        CDR_LE,
        h["stamp"]["sec"],
        h["stamp"]["nanosec"],
        n,
        fid,
        lin["x"],
        lin["y"],
        lin["z"],
        ang["x"],
        ang["y"],
        ang["z"],
        *tw["covariance"],
    )


def encode_quality(m: dict[str, Any]) -> bytes:
    """CDR of a ``quality_message`` dict."""
    h = m["header"]
    texts = [
        _text(v)
        for v in (
            h["frame_id"],
            m["quality_source"],
            m["date_source"],
            m["station_id"],
            m["mode_indicator"],
            m["talkers"],
        )
    ]
    (n0, fid), (n1, src), (n2, date), (n3, station), (n4, mode), (n5, talkers) = texts
    return cdr_struct(QUALITY_LAYOUT, (n0, n1, n2, n3, n4, n5)).pack(
        CDR_LE,
        h["stamp"]["sec"],
        h["stamp"]["nanosec"],
        n0,
        fid,
        m["quality"],
        n1,
        src,
        m["utc_ns"],
        n2,
        date,
        m["satellites"],
        m["hdop"],
        m["pdop"],
        m["vdop"],
        m["fix_mode"],
        m["age_of_corrections_s"],
        n3,
        station,
        m["altitude_msl_m"],
        m["geoid_separation_m"],
        m["std_lat_m"],
        m["std_lon_m"],
        m["std_alt_m"],
        m["speed_mps"],
        m["course_deg"],
        n4,
        mode,
        n5,
        talkers,
        m["sentences"],
        m["epochs_missed"],
    )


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
