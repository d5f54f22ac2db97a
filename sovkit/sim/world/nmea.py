"""NMEA 0183 sentences for GNSS epochs (pynmeagps; CR LF, valid checksums) and trajectories.

Used by the fake receiver and the simulator. Positions are written in high-precision
form (7 decimals of arc minutes, 0.2 mm), speeds in knots and km/h, and ``alt`` (height
above the WGS 84 ellipsoid) goes into GGA/GNS as the altitude with a geoid separation of
``GEOID_SEPARATION_M`` = 0, so a decoder gets ``alt`` back as NavSatFix altitude.
"""

from __future__ import annotations

import csv
import datetime as dt
import math
import random
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

from pynmeagps import GET, NMEAMessage

from sovkit.drivers.gnss.epoch import KNOT_MPS
from sovkit.errors import ConfigError

DAY_NS = 86_400_000_000_000
GEOID_SEPARATION_M = 0.0
MODE_LETTER = {0: "N", 1: "A", 2: "D", 3: "P", 4: "R", 5: "F", 6: "E", 7: "M", 8: "S"}
SUPPORTED = ("GGA", "RMC", "VTG", "GST", "ZDA", "GSA", "GNS", "GLL")
_EPOCH = dt.date(1970, 1, 1)


@dataclass
class GnssEpoch:
    """What a receiver reports for one epoch (``quality`` is the GGA code, 0 = no fix)."""

    utc_ns: int
    lat: float
    lon: float
    alt: float  # m above the WGS 84 ellipsoid
    speed_mps: float
    course_deg: float
    quality: int
    satellites: int = 20
    hdop: float = 0.6
    std_lat_m: float | None = None
    std_lon_m: float | None = None
    std_alt_m: float | None = None
    age_s: float | None = None


def utc_parts(utc_ns: int) -> tuple[dt.date, dt.time]:
    """UTC date and time of day (µs resolution) of ns since 1970."""
    days, rem = divmod(utc_ns, DAY_NS)
    us = rem // 1000
    s, us = divmod(us, 1_000_000)
    h, s = divmod(s, 3600)
    m, s = divmod(s, 60)
    return _EPOCH + dt.timedelta(days=days), dt.time(h, m, s, us)


def _f(value: float | None, digits: int) -> str:
    return "" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def _sentence(talker: str, msgid: str, **fields: object) -> bytes:
    return NMEAMessage(talker, msgid, GET, hpnmeamode=True, **fields).serialize()  # type: ignore[no-any-return]


def epoch_sentences(
    epoch: GnssEpoch,
    talker: str = "GN",
    sentences: Sequence[str] = ("GGA", "RMC", "VTG", "GST", "ZDA"),
) -> bytes:
    """The sentences of one epoch, in the order given."""
    e = epoch
    date, tod = utc_parts(e.utc_ns)
    fix = e.quality > 0
    mode = MODE_LETTER.get(e.quality, "A")
    pos: dict[str, object] = {"lat": e.lat, "lon": e.lon} if fix else {"lat": "", "lon": ""}
    knots = _f(e.speed_mps / KNOT_MPS, 3) if fix else ""
    kmh = _f(e.speed_mps * 3.6, 3) if fix else ""
    course = _f(e.course_deg % 360.0, 2) if fix else ""
    alt = _f(e.alt - GEOID_SEPARATION_M, 3) if fix else ""
    sep = _f(GEOID_SEPARATION_M, 3) if fix else ""
    hdop = _f(e.hdop, 2) if fix else ""
    age = _f(e.age_s, 1) if fix and e.age_s is not None else ""
    sats = e.satellites if fix else 0
    out = []
    for kind in sentences:
        if kind == "GGA":
            out.append(
                _sentence(
                    talker,
                    "GGA",
                    time=tod,
                    **pos,
                    quality=e.quality,
                    numSV=sats,
                    HDOP=hdop,
                    alt=alt,
                    altUnit="M",
                    sep=sep,
                    sepUnit="M",
                    diffAge=age,
                    diffStation="0000" if age else "",
                )
            )
        elif kind == "RMC":
            out.append(
                _sentence(
                    talker,
                    "RMC",
                    time=tod,
                    status="A" if fix else "V",
                    **pos,
                    spd=knots,
                    cog=course,
                    date=date,
                    mv="",
                    mvEW="",
                    posMode=mode,
                    navStatus="V",
                )
            )
        elif kind == "VTG":
            out.append(
                _sentence(
                    talker,
                    "VTG",
                    cogt=course,
                    cogtUnit="T",
                    cogm="",
                    cogmUnit="M",
                    sogn=knots,
                    sognUnit="N",
                    sogk=kmh,
                    sogkUnit="K",
                    posMode=mode,
                )
            )
        elif kind == "GST":
            lat_s, lon_s, alt_s = (_f(v, 3) if fix else "" for v in (e.std_lat_m, e.std_lon_m, e.std_alt_m))
            major = _f(max(e.std_lat_m or 0.0, e.std_lon_m or 0.0), 3) if fix and lat_s and lon_s else ""
            out.append(
                _sentence(
                    talker,
                    "GST",
                    time=tod,
                    rangeRms="",
                    stdMajor=major,
                    stdMinor=major and _f(min(e.std_lat_m or 0.0, e.std_lon_m or 0.0), 3),
                    orient="0.0" if major else "",
                    stdLat=lat_s,
                    stdLong=lon_s,
                    stdAlt=alt_s,
                )
            )
        elif kind == "ZDA":
            out.append(
                _sentence(
                    talker,
                    "ZDA",
                    time=tod,
                    day=f"{date.day:02d}",
                    month=f"{date.month:02d}",
                    year=f"{date.year:04d}",
                    ltzh="00",
                    ltzn="00",
                )
            )
        elif kind == "GSA":
            ids = {f"svid_{i:02d}": f"{i:02d}" if fix and i <= min(sats, 12) else "" for i in range(1, 13)}
            out.append(
                _sentence(
                    talker,
                    "GSA",
                    opMode="A",
                    navMode=3 if fix else 1,
                    **ids,
                    PDOP=_f(e.hdop * 1.8, 2) if fix else "",
                    HDOP=hdop,
                    VDOP=_f(e.hdop * 1.5, 2) if fix else "",
                    systemId="1",
                )
            )
        elif kind == "GNS":
            out.append(
                _sentence(
                    talker,
                    "GNS",
                    time=tod,
                    **pos,
                    posMode=mode * 2,
                    numSV=sats,
                    HDOP=hdop,
                    alt=alt,
                    sep=sep,
                    diffAge=age,
                    diffStation="0000" if age else "",
                    navStatus="V",
                )
            )
        elif kind == "GLL":
            out.append(_sentence(talker, "GLL", **pos, time=tod, status="A" if fix else "V", posMode=mode))
        else:
            raise ValueError(f"sentence {kind!r}: can generate {', '.join(SUPPORTED)}")
    return b"".join(out)


# trajectories ------------------------------------------------------------------------

WGS84_A, WGS84_E2 = 6378137.0, 6.69437999014e-3
# 1-sigma horizontal / vertical position noise (m) and speed noise (m/s) per fix quality
NOISE = {4: (0.01, 0.02, 0.02), 5: (0.2, 0.4, 0.03), 2: (0.5, 1.0, 0.05)}
NOISE_DEFAULT = (1.5, 3.0, 0.1)
TRAJECTORY_COLUMNS = ("t_s", "speed_mps", "course_deg", "quality")
OPTIONAL_COLUMNS = ("lat_deg", "lon_deg", "alt_m", "satellites", "hdop", "age_s", "talker")


def radii(lat_deg: float) -> tuple[float, float]:
    """Meridional and prime-vertical radii of curvature (m) at a latitude."""
    s = math.sin(math.radians(lat_deg))
    w = 1.0 - WGS84_E2 * s * s
    return WGS84_A * (1.0 - WGS84_E2) / w**1.5, WGS84_A / math.sqrt(w)


def offset(lat: float, lon: float, north_m: float, east_m: float) -> tuple[float, float]:
    """A position moved by small north/east distances (local tangent plane)."""
    m, n = radii(lat)
    return lat + math.degrees(north_m / m), lon + math.degrees(east_m / (n * math.cos(math.radians(lat))))


@dataclass
class TrajectoryPoint:
    """The true state at ``t_s`` (position in degrees / m above the ellipsoid)."""

    t_s: float
    lat: float
    lon: float
    alt: float
    speed_mps: float
    course_deg: float
    quality: int
    satellites: int = 20
    hdop: float = 0.6
    age_s: float | None = None
    talker: str = ""


def _course_between(c0: float, c1: float, f: float) -> float:
    return (c0 + f * ((c1 - c0 + 180.0) % 360.0 - 180.0)) % 360.0


class TrajectorySource(Protocol):
    """What the fake receiver streams from: the true state ``t`` s after its first epoch."""

    @property
    def duration(self) -> float:
        """Seconds the source lasts (``math.inf``: until stopped)."""

    def state(self, t: float) -> TrajectoryPoint:
        """The true state at ``t``."""


class Trajectory:
    """Rows of :class:`TrajectoryPoint`; speed and course interpolate linearly, the rest steps.

    Rows without a position are dead-reckoned from the previous row (speed and course
    integrated on the ellipsoid's local tangent plane), so a drive can be written as a speed
    and course profile from one starting point. After the last row the state holds (and the
    position keeps moving at the last speed) until ``duration``.
    """

    def __init__(self, rows: list[TrajectoryPoint], *, duration: float | None = None) -> None:
        if not rows:
            raise ValueError("a trajectory needs at least one row")
        self.rows = sorted(rows, key=lambda r: r.t_s)
        self.duration = self.rows[-1].t_s if duration is None else duration

    @classmethod
    def default(cls) -> Trajectory:
        """10 m/s on a straight line heading 60°, RTK fixed, without end."""
        return cls([TrajectoryPoint(0.0, 31.2304, 121.4737, 10.0, 10.0, 60.0, 4)], duration=math.inf)

    def state(self, t: float) -> TrajectoryPoint:
        """The true state at ``t`` seconds."""
        rows = self.rows
        i = next((j for j in range(len(rows) - 1, -1, -1) if rows[j].t_s <= t), 0)
        a = rows[i]
        b = rows[i + 1] if i + 1 < len(rows) else a
        lat, lon, speed, course, f = _advance(a, b, t)
        return TrajectoryPoint(
            t, lat, lon, a.alt + f * (b.alt - a.alt), speed, course, a.quality, a.satellites, a.hdop, a.age_s, a.talker
        )


def _advance(a: TrajectoryPoint, b: TrajectoryPoint, t: float) -> tuple[float, float, float, float, float]:
    """Position, speed and course at ``t`` from row ``a`` towards row ``b`` (speed, course linear)."""
    span = b.t_s - a.t_s
    f = min(1.0, max(0.0, (t - a.t_s) / span)) if span > 0 else 0.0
    speed = a.speed_mps + f * (b.speed_mps - a.speed_mps)
    course = _course_between(a.course_deg, b.course_deg, f)
    dist = max(0.0, t - a.t_s) * (a.speed_mps + speed) / 2.0
    mid = math.radians(_course_between(a.course_deg, course, 0.5))
    lat, lon = offset(a.lat, a.lon, dist * math.cos(mid), dist * math.sin(mid))
    return lat, lon, speed, course, f


def load_trajectory(path: str | Path) -> Trajectory:
    """Read a trajectory CSV (``#`` comments; a header row naming the columns).

    Required: ``t_s, speed_mps, course_deg, quality``; optional: ``lat_deg, lon_deg, alt_m``
    (in the first row at least: later rows without them are dead-reckoned), ``satellites,
    hdop, age_s, talker``.
    """
    p = Path(path)
    try:
        lines = [ln for ln in p.read_text(encoding="utf-8").splitlines() if ln.strip() and not ln.startswith("#")]
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read trajectory ({exc.strerror})") from exc
    reader = csv.DictReader(lines)
    names = reader.fieldnames or []
    missing = [c for c in TRAJECTORY_COLUMNS if c not in names]
    unknown = [c for c in names if c not in TRAJECTORY_COLUMNS + OPTIONAL_COLUMNS]
    if missing or unknown:
        raise ConfigError(
            f"{p}: columns {', '.join(missing)} missing / {', '.join(unknown)} unknown; "
            f"expected {', '.join(TRAJECTORY_COLUMNS)} and optionally {', '.join(OPTIONAL_COLUMNS)}"
        )
    rows: list[TrajectoryPoint] = []
    for n, row in enumerate(reader, start=2):
        try:
            rows.append(_row(row, rows[-1] if rows else None))
        except (ValueError, TypeError) as exc:
            raise ConfigError(f"{p}: data row {n - 1}: {exc}") from exc
    if not rows:
        raise ConfigError(f"{p}: no data rows")
    return Trajectory(rows)


def _row(row: dict[str, str | None], prev: TrajectoryPoint | None) -> TrajectoryPoint:
    def get(name: str) -> str:
        return (row.get(name) or "").strip()

    t, speed, course = float(get("t_s")), float(get("speed_mps")), float(get("course_deg"))
    quality = int(get("quality"))
    if not 0 <= quality <= 9 or speed < 0:
        raise ValueError(f"quality {quality} (0..9) or speed {speed} (>= 0) out of range")
    if get("lat_deg") and get("lon_deg"):
        lat, lon = float(get("lat_deg")), float(get("lon_deg"))
    elif prev is not None:
        lat, lon, *_ = _advance(prev, TrajectoryPoint(t, math.nan, math.nan, prev.alt, speed, course, quality), t)
    else:
        raise ValueError("the first row needs lat_deg and lon_deg")
    alt = float(get("alt_m")) if get("alt_m") else (prev.alt if prev else 0.0)
    return TrajectoryPoint(
        t,
        lat,
        lon,
        alt,
        speed,
        course,
        quality,
        int(get("satellites")) if get("satellites") else 20,
        float(get("hdop")) if get("hdop") else 0.6,
        float(get("age_s")) if get("age_s") else None,
        get("talker"),
    )


def noisy_epoch(
    truth: TrajectoryPoint,
    utc_ns: int,
    quality: int,
    rng: random.Random,
    *,
    scale: float = 1.0,
    age_s: float | None = None,
) -> GnssEpoch:
    """What a receiver with ``quality`` reports for ``truth``: position/speed noise and its GST sigmas."""
    sh, sv, ss = NOISE.get(quality, NOISE_DEFAULT)
    sh, sv, ss = sh * scale, sv * scale, ss * scale
    lat, lon = offset(truth.lat, truth.lon, rng.gauss(0.0, sh) if sh else 0.0, rng.gauss(0.0, sh) if sh else 0.0)
    speed = max(0.0, truth.speed_mps + (rng.gauss(0.0, ss) if ss else 0.0))
    course = truth.course_deg + (math.degrees(rng.gauss(0.0, ss / max(truth.speed_mps, 0.5))) if ss else 0.0)
    return GnssEpoch(
        utc_ns,
        lat,
        lon,
        truth.alt + (rng.gauss(0.0, sv) if sv else 0.0),
        speed,
        course % 360.0,
        quality,
        truth.satellites,
        truth.hdop,
        max(sh, 0.001),
        max(sh, 0.001),
        max(sv, 0.001),
        age_s,
    )
