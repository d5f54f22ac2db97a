"""Shared helpers for the GNSS tests: protocol configs, generated streams, decoding records."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

from sovkit.drivers.gnss.config import NmeaSerialConfig
from sovkit.drivers.gnss.nmea import NmeaProtocol
from sovkit.record import Record
from sovkit.schemas.registry import decoder
from sovkit.sim.world.nmea import GnssEpoch, epoch_sentences

T0 = 1_797_000_000_000_000_000  # 2026-12-11 14:40 UTC, on the UTC grid (ns)
SCHEMAS = {
    "/gnss/fix": "sensor_msgs/msg/NavSatFix",
    "/gnss/velocity": "geometry_msgs/msg/TwistWithCovarianceStamped",
    "/gnss/quality": "sov_msgs/msg/GnssQuality",
    "/gnss/nmea": "nmea_msgs/msg/Sentence",
    "/gnss/raw": "sov_msgs/msg/RawChunk",
}


def config(**overrides: Any) -> NmeaSerialConfig:
    """A protocol config that releases epochs at once (no stamping hold)."""
    return NmeaSerialConfig(**{"kind": "nmea-serial", "port": "loop://", "hold_seconds": 0.0, **overrides})


def epochs(n: int, *, rate: float = 10.0, t0: int = T0, **fields: Any) -> list[GnssEpoch]:
    """``n`` epochs on the UTC grid moving east-north-east at 8 m/s."""
    period = round(1e9 / rate)
    base: dict[str, Any] = {
        "lat": 31.2,
        "lon": 121.4,
        "alt": 12.5,
        "speed_mps": 8.0,
        "course_deg": 70.0,
        "quality": 4,
        "std_lat_m": 0.01,
        "std_lon_m": 0.012,
        "std_alt_m": 0.02,
        "age_s": 1.0,
    }
    base.update(fields)
    out = []
    for k in range(n):
        e = GnssEpoch(utc_ns=t0 + k * period, **base)
        e.lat += k * 1e-6
        e.lon += k * 2e-6
        out.append(e)
    return out


def bursts(eps: Sequence[GnssEpoch], latency_ns: int = 30_000_000, **kw: Any) -> list[tuple[bytes, int]]:
    """(bytes of one epoch, host receive time) per epoch."""
    return [(epoch_sentences(e, **kw), e.utc_ns + latency_ns) for e in eps]


def run(proto: NmeaProtocol, chunks: Iterable[tuple[bytes, int]], flush: bool = True) -> list[Record]:
    """Feed chunks (and flush) and return all records."""
    out: list[Record] = []
    last = 0
    for data, host in chunks:
        out += proto.feed(data, host)
        last = host
    if flush:
        out += proto.flush(last + 1)
    return out


def decoded(records: Iterable[Record]) -> dict[str, list[Any]]:
    """Records decoded with the generic decoders, by topic."""
    out: dict[str, list[Any]] = defaultdict(list)
    for r in records:
        out[r.topic].append(decoder(SCHEMAS[r.topic])(r.data))
    return out


def stamp_ns(msg: Any) -> int:
    """Header stamp of a decoded message in ns."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
