"""NMEA sentences -> epochs -> one merged GNSS solution per epoch (pure, no I/O).

An *epoch* is the set of sentences that share one UTC time of day. Sentences without a
time (VTG, GSA, ...) join the epoch that is open when they arrive; the ones that arrive
between two epochs are split where the receive times show the pause between the
receiver's output bursts (sentences before the pause close the old epoch, the ones after
it open the new one). Without timing information (bytes fed at one time) a sentence type
the old epoch already has starts the new one; the others stay with the old epoch. An
epoch closes when a sentence with another time arrives, when the configured cycle-ending
sentence arrives, or after a silence of ``timeout_ns``.
"""

from __future__ import annotations

import datetime as dt
import itertools
import math
from dataclasses import dataclass, field
from typing import Any

VALID, BAD_CHECKSUM, MALFORMED = "valid", "bad_checksum", "malformed"
TIMED = frozenset({"GGA", "RMC", "GNS", "GLL", "GST", "ZDA"})
DECODED = TIMED | {"VTG", "GSA"}
POSITION = ("GGA", "GNS", "RMC", "GLL")  # position sources, in order of preference
KNOT_MPS = 1852.0 / 3600.0
NAN = math.nan
MAX_LOOSE = 256  # untimed sentences kept while no epoch is open

# NMEA 2.3+ mode letters -> GGA quality; the best letter wins for multi-system GNS modes
MODE_QUALITY = {"R": 4, "F": 5, "D": 2, "P": 3, "A": 1, "E": 6, "S": 8, "M": 7, "N": 0}
MODE_RANK = "RFDPAESMN"
SERVICE_OF_TALKER = {"GP": 1, "GL": 2, "GB": 4, "BD": 4, "GA": 8}
SERVICE_OF_SYSTEM = {1: 1, 2: 2, 3: 8, 4: 4}  # NMEA 4.11 GSA system id -> NavSatStatus bit


@dataclass(slots=True)
class Sentence:
    """One sentence as received: raw text (no line end), verdict, decoded message if used."""

    raw: bytes
    host_ns: int
    verdict: str
    talker: str = ""
    msgid: str = ""
    msg: Any = None  # pynmeagps NMEAMessage for the types in DECODED
    tod_ns: int | None = None  # UTC time of day (ns) of TIMED types with a valid time


@dataclass(slots=True)
class Epoch:
    """Sentences of one UTC time of day, in arrival order."""

    tod_ns: int
    sentences: list[Sentence]

    @property
    def first_host_ns(self) -> int:
        """Receive time of the epoch's first sentence (closest to the measurement)."""
        return self.sentences[0].host_ns

    @property
    def last_host_ns(self) -> int:
        """Receive time of the epoch's last sentence."""
        return self.sentences[-1].host_ns


class EpochAssembler:
    """Group decoded sentences into epochs; ``add`` returns the epochs it closed."""

    def __init__(self, *, end_msgid: str = "", timeout_ns: int = 2_000_000_000, min_gap_ns: int = 2_000_000) -> None:
        self.end_msgid = end_msgid
        self.timeout_ns = timeout_ns
        self.min_gap_ns = min_gap_ns
        self._current: Epoch | None = None
        self._loose: list[Sentence] = []  # untimed, since the last timed sentence
        self._last_timed_ns = 0
        self._last_ns: int | None = None
        self._closed_tod: int | None = None
        self.late = 0  # timed sentences of an epoch that was already closed
        self.unassigned = 0  # untimed sentences dropped while no epoch was open

    def add(self, s: Sentence) -> list[Epoch]:
        """Add one valid sentence (verdict VALID)."""
        last, self._last_ns = self._last_ns, s.host_ns
        out = [] if last is None or s.host_ns - last < self.timeout_ns else self._timed_out()
        if s.tod_ns is None:
            self._loose.append(s)
            if self._current is None and len(self._loose) > MAX_LOOSE:
                del self._loose[0]
                self.unassigned += 1
            return out
        cur = self._current
        if s.tod_ns == self._closed_tod and (cur is None or cur.tod_ns != s.tod_ns):
            self.late += 1
            return out
        if cur is None:
            self._current = Epoch(s.tod_ns, [*self._loose, s])
        elif s.tod_ns == cur.tod_ns:
            cur.sentences.extend(self._loose)
            cur.sentences.append(s)
        else:
            k = self._split(s.host_ns)
            cur.sentences.extend(self._loose[:k])
            self._closed_tod = cur.tod_ns
            out.append(cur)
            self._current = Epoch(s.tod_ns, [*self._loose[k:], s])
        self._loose = []
        self._last_timed_ns = s.host_ns
        if self.end_msgid and s.msgid == self.end_msgid:
            out.extend(self._close())
        return out

    def poll(self, host_ns: int) -> list[Epoch]:
        """Close the open epoch after ``timeout_ns`` of silence."""
        if self._last_ns is None or host_ns - self._last_ns < self.timeout_ns:
            return []
        return self._timed_out()

    def _timed_out(self) -> list[Epoch]:
        if self._current is None:
            self.unassigned += len(self._loose)
            self._loose = []
            return []
        return self._close()

    def flush(self) -> list[Epoch]:
        """Close the open epoch (end of data)."""
        return self._close()

    def _close(self) -> list[Epoch]:
        cur = self._current
        if cur is None:
            return []
        cur.sentences.extend(self._loose)
        self._loose = []
        self._current = None
        self._closed_tod = cur.tod_ns
        return [cur]

    def _split(self, next_ns: int) -> int:
        """How many loose sentences still belong to the closing epoch (split at the pause)."""
        loose = self._loose
        if not loose:
            return 0
        times = [self._last_timed_ns, *(x.host_ns for x in loose), next_ns]
        gaps = [b - a for a, b in itertools.pairwise(times)]
        best = max(gaps)
        if best >= self.min_gap_ns:
            return max(i for i, g in enumerate(gaps) if g == best)
        # no pause to see: a sentence type the epoch already has starts the next one
        assert self._current is not None
        seen = {(x.talker, x.msgid) for x in self._current.sentences}
        return next((i for i, x in enumerate(loose) if (x.talker, x.msgid) in seen), len(loose))


@dataclass(slots=True)
class GnssSolution:
    """What one epoch says, merged from its sentences (NaN / 0 / "" where not reported)."""

    tod_ns: int
    first_host_ns: int
    last_host_ns: int
    sentences: int
    date: dt.date | None = None
    date_source: str = ""
    has_position: bool = False  # a GGA/GNS/RMC/GLL was part of the epoch
    quality: int = 0
    quality_source: str = ""
    position_talker: str = ""
    lat: float = NAN
    lon: float = NAN
    alt_msl: float = NAN
    geoid_sep: float = NAN
    satellites: int = 0
    hdop: float = NAN
    pdop: float = NAN
    vdop: float = NAN
    fix_mode: int = 0
    age_s: float = NAN
    station: str = ""
    std_lat: float = NAN
    std_lon: float = NAN
    std_alt: float = NAN
    speed_mps: float = NAN
    course_deg: float = NAN
    mode: str = ""
    talkers: list[str] = field(default_factory=list)
    service: int = 0

    @property
    def valid(self) -> bool:
        """A fix: quality above 0 and a position."""
        return self.quality > 0 and math.isfinite(self.lat) and math.isfinite(self.lon)


def num(value: Any) -> float:
    """A reported number, NaN when the field was empty."""
    return float(value) if isinstance(value, int | float) and not isinstance(value, bool) else NAN


def mode_quality(mode: Any) -> int | None:
    """Best GGA-equivalent quality among mode letters ('A', 'RRN', ...); None if no letters."""
    if not isinstance(mode, str) or not mode:
        return None
    letters = [c for c in MODE_RANK if c in mode]
    return MODE_QUALITY[letters[0]] if letters else None


def attr(msg: Any, name: str) -> Any:
    """A decoded field; "" when the receiver's NMEA version does not send it."""
    return getattr(msg, name, "")


def _quality_of(s: Sentence) -> int:
    m = s.msg
    if s.msgid == "GGA":
        q = attr(m, "quality")
        return q if isinstance(q, int) and 0 <= q <= 255 else 0  # 0..8 defined; others kept as reported
    if s.msgid == "GNS":
        return mode_quality(attr(m, "posMode")) or 0
    if attr(m, "status") != "A":  # RMC, GLL
        return 0
    q = mode_quality(attr(m, "posMode"))
    return 1 if q is None else q


def _date_of(by_type: dict[str, list[Sentence]]) -> tuple[dt.date | None, str]:
    for zda in by_type["ZDA"][:1]:
        m = zda.msg
        try:
            return dt.date(attr(m, "year"), attr(m, "month"), attr(m, "day")), "zda"
        except (TypeError, ValueError):
            pass
    for rmc in by_type["RMC"][:1]:
        if isinstance(attr(rmc.msg, "date"), dt.date):
            return rmc.msg.date, "rmc"
    return None, ""


def _system_bit(system: Any) -> int:
    try:
        return SERVICE_OF_SYSTEM.get(int(system, 16), 0) if isinstance(system, str) else 0
    except ValueError:
        return 0


def merge(epoch: Epoch) -> GnssSolution:
    """Merge one epoch's sentences into a solution (rules in docs/protocols/gnss.md)."""
    by_type: dict[str, list[Sentence]] = {t: [] for t in (*POSITION, "GSA", "GST", "VTG", "ZDA")}
    talkers = set()
    for s in epoch.sentences:
        if s.msg is not None:
            by_type[s.msgid].append(s)
        if len(s.talker) == 2:
            talkers.add(s.talker)
    used = [s for group in by_type.values() for s in group]
    sol = GnssSolution(epoch.tod_ns, epoch.first_host_ns, epoch.last_host_ns, len(epoch.sentences))
    sol.date, sol.date_source = _date_of(by_type)
    sol.talkers = sorted(talkers)
    ggas = sorted(by_type["GGA"], key=lambda s: s.tod_ns is None)  # a GGA with a time first, then GN
    primary = next((s for s in ggas if s.talker == "GN" and s.tod_ns is not None), ggas[0] if ggas else None)
    if primary is None:
        primary = next((by_type[t][0] for t in POSITION[1:] if by_type[t]), None)
    sol.has_position = primary is not None
    service = 0
    for s in used:
        service |= SERVICE_OF_TALKER.get(s.talker, 0)
    for s in by_type["GSA"]:
        service |= _system_bit(attr(s.msg, "systemId"))
    sol.service = service
    if primary is not None:
        sol.quality = _quality_of(primary)
        sol.quality_source = primary.talker + primary.msgid
        sol.position_talker = primary.talker
        _position(sol, primary, by_type)
    counts = [n for t in ("GGA", "GNS") for s in by_type[t] if isinstance(n := attr(s.msg, "numSV"), int)]
    if counts:
        sol.satellites = max(counts)
    elif by_type["GSA"]:
        ids = {attr(s.msg, f"svid_{i:02d}") for s in by_type["GSA"] for i in range(1, 13)}
        sol.satellites = len({i for i in ids if isinstance(i, int)})
    gsa = next((s.msg for s in by_type["GSA"] if isinstance(attr(s.msg, "PDOP"), float)), None)
    if gsa is not None:
        sol.pdop, sol.vdop = num(attr(gsa, "PDOP")), num(attr(gsa, "VDOP"))
        if math.isnan(sol.hdop):
            sol.hdop = num(attr(gsa, "HDOP"))
    sol.fix_mode = next((n for s in by_type["GSA"] if isinstance(n := attr(s.msg, "navMode"), int)), 0)
    if by_type["GST"]:
        g = by_type["GST"][0].msg
        sol.std_lat, sol.std_lon, sol.std_alt = num(attr(g, "stdLat")), num(attr(g, "stdLong")), num(attr(g, "stdAlt"))
    _velocity(sol, by_type)
    modes = [attr(s.msg, "posMode") for t in ("GNS", "RMC", "GLL", "VTG") for s in by_type[t]]
    sol.mode = next((m for m in modes if isinstance(m, str) and m), "")
    return sol


def _has_position(msg: Any) -> bool:
    return isinstance(attr(msg, "lat"), float) and isinstance(attr(msg, "lon"), float)


def _position(sol: GnssSolution, primary: Sentence, by_type: dict[str, list[Sentence]]) -> None:
    m = primary.msg
    if primary.msgid in ("GGA", "GNS"):
        sol.hdop = num(attr(m, "HDOP"))
        sol.age_s = num(attr(m, "diffAge"))
        station = attr(m, "diffStation")
        sol.station = "" if station == "" else str(station)
    if sol.quality <= 0:
        return
    candidates = [primary, *(x for t in POSITION for x in by_type[t])]
    source = next((s.msg for s in candidates if _has_position(s.msg)), None)
    if source is None:
        return
    sol.lat, sol.lon = source.lat, source.lon
    alts = [s.msg for s in candidates if s.msgid in ("GGA", "GNS") and isinstance(attr(s.msg, "alt"), float)]
    if alts:
        sol.alt_msl, sol.geoid_sep = alts[0].alt, num(attr(alts[0], "sep"))


def _velocity(sol: GnssSolution, by_type: dict[str, list[Sentence]]) -> None:
    if sol.quality <= 0:
        return
    for s in by_type["RMC"]:
        m = s.msg
        if attr(m, "status") == "A" and isinstance(attr(m, "spd"), float):
            sol.speed_mps = m.spd * KNOT_MPS
            sol.course_deg = num(attr(m, "cog"))
            break
    for s in by_type["VTG"]:
        m = s.msg
        if attr(m, "posMode") == "N":
            continue
        if math.isnan(sol.speed_mps):
            sogk = attr(m, "sogk")
            sol.speed_mps = sogk / 3.6 if isinstance(sogk, float) else num(attr(m, "sogn")) * KNOT_MPS
        if math.isnan(sol.course_deg):
            sol.course_deg = num(attr(m, "cogt"))
        break
