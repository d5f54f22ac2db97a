"""``/sim/truth``: the ground truth of a simulated drive, every 10 ms (``sov_msgs/msg/SimTruth``).

Each message holds the state at its stamp (distance s of the reference point, speed,
acceleration, the segment's road type and lighting, the commanded GNSS fix, the antenna's
true ENU and WGS84 position and course) and, per device, the true measurement time,
MCAP sequence and s of everything measured in [stamp, stamp + 10 ms). So the truth of
every tire sample, GNSS epoch and camera exposure is in the log, and s at any other time
comes from interpolating the 100 Hz state (or exactly from the scenario, which is
attached to the log). :func:`read_truth` turns the topic back into numpy arrays.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from sovkit.acquisition.reader import LogReader
from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import decoder, encoder, header
from sovkit.sim.world.gnss import GnssTrajectory
from sovkit.sim.world.route import Route
from sovkit.sim.world.vehicle import SpeedProfile

TOPIC = "/sim/truth"
SCHEMA = "sov_msgs/msg/SimTruth"
SPEC = TopicSpec(TOPIC, SCHEMA)
PERIOD_NS = 10_000_000
BLOCK = 100  # intervals computed together (1 s of truth)
I64 = npt.NDArray[np.int64]
F64 = npt.NDArray[np.float64]


class MeasuringDevice(Protocol):
    """A simulated device that can say what it measured when."""

    topic: str

    def measured(self, a: int, b: int) -> object:
        """Measured(true_ns, sequence) in [a, b)."""


class TruthStream:
    """Build ``/sim/truth`` records for consecutive 10 ms intervals."""

    def __init__(
        self,
        *,
        profile: SpeedProfile,
        route: Route,
        gnss: GnssTrajectory,
        devices: dict[str, MeasuringDevice],
        t0_ns: int,
        end_ns: int,
    ) -> None:
        self.profile, self.route, self.gnss = profile, route, gnss
        self.devices = devices
        self.t0, self.end = t0_ns, end_ns
        self._encode = encoder(SCHEMA)

    def records(self, k0: int, n: int) -> list[Record]:
        """The messages of intervals k0 .. k0 + n - 1 (interval k: [t0 + k * 10 ms, t0 + (k + 1) * 10 ms)).

        The state of all n intervals is computed at once (the profile, route and GNSS truth are
        vectorised); each device is asked once for what it measured in the whole span and its
        measurements are split by true time into the intervals.
        """
        ks = np.arange(k0, k0 + n, dtype=np.int64)
        a = self.t0 + ks * PERIOD_NS
        t = ks * PERIOD_NS / 1e9
        s = self.profile.distance(t)
        seg_k, _, into = self.route.locate(s)
        tr = self.gnss.truth(t)
        speed, accel = self.profile.speed(t), self.profile.accel(t)
        per_device = [self._split(name, dev, int(a[0]), n) for name, dev in self.devices.items()]
        out = []
        for j in range(n):
            seg = self.route.segment(int(seg_k[j]))
            sj = float(s[j])
            msg = {
                "header": header(int(a[j]), "sim"),
                "scenario_time_ns": int(ks[j]) * PERIOD_NS,
                "distance_m": sj,
                "speed_mps": float(speed[j]),
                "accel_mps2": float(accel[j]),
                "segment_index": int(seg_k[j]) & 0xFFFFFFFF,
                "segment_start_m": sj - float(into[j]),
                "road_type": seg.road,
                "lighting": seg.lighting,
                "gnss_fix": self.gnss.fix_mode(float(t[j])),
                "east_m": float(tr.east[j]),
                "north_m": float(tr.north[j]),
                "up_m": float(tr.up[j]),
                "latitude_deg": float(tr.lat[j]),
                "longitude_deg": float(tr.lon[j]),
                "altitude_m": float(tr.alt[j]),
                "course_deg": float(tr.course_deg[j]),
                "samples": [d[j] for d in per_device if j in d],
            }
            out.append(Record(TOPIC, int(a[j]), int(a[j]), self._encode(msg), int(ks[j]) & 0xFFFFFFFF))
        return out

    def _split(self, name: str, dev: MeasuringDevice, a0: int, n: int) -> dict[int, dict[str, object]]:
        """What ``dev`` measured in [a0, a0 + n * 10 ms), as the ``samples`` entry of each interval that has any."""
        m = dev.measured(a0, a0 + n * PERIOD_NS)
        true_ns = m.true_ns  # type: ignore[attr-defined]
        seq = m.sequence & 0xFFFFFFFF  # type: ignore[attr-defined]
        dist = self.profile.distance((true_ns - self.t0) / 1e9)
        where = (true_ns - a0) // PERIOD_NS
        order = np.argsort(where, kind="stable")  # devices give their measurements in time order: a no-op
        where, true_ns, seq, dist = where[order], true_ns[order], seq[order], dist[order]
        bounds = np.searchsorted(where, np.arange(n + 1)).tolist()
        return {
            j: {
                "device": name,
                "topic": dev.topic,
                "true_ns": true_ns[lo:hi].tolist(),
                "sequence": seq[lo:hi].tolist(),
                "distance_m": dist[lo:hi].tolist(),
            }
            for j, (lo, hi) in enumerate(pairwise(bounds))
            if hi > lo
        }

    def events(self) -> Iterator[tuple[int, Record]]:
        """(log time, record) for every interval up to the end, computed a block of intervals at a time."""
        total = (self.end - self.t0) // PERIOD_NS + 1 if self.end >= self.t0 else 0
        for k0 in range(0, total, BLOCK):
            for rec in self.records(k0, min(BLOCK, total - k0)):
                yield rec.log_time, rec


@dataclass
class DeviceTruth:
    """One device's measurements over a whole log."""

    topic: str
    true_ns: I64
    sequence: I64
    distance_m: F64


@dataclass
class Truth:
    """``/sim/truth`` of a log as arrays (state at 100 Hz, measurements per device)."""

    stamp_ns: I64
    distance_m: F64
    speed_mps: F64
    road_type: list[str]
    lighting: list[str]
    segment_index: I64
    gnss_fix: list[str]
    latitude_deg: F64
    longitude_deg: F64
    devices: dict[str, DeviceTruth] = field(default_factory=dict)

    def distance_at(self, host_ns: npt.ArrayLike) -> F64:
        """Reference-point distance at host times (linear between 10 ms states)."""
        return np.interp(np.asarray(host_ns, dtype=np.float64), self.stamp_ns.astype(np.float64), self.distance_m)


def read_truth(path: str | Path, topic: str = TOPIC) -> Truth:
    """Read ``/sim/truth`` of a simulated log into arrays."""
    decode = decoder(SCHEMA)
    cols: dict[str, list[object]] = {
        k: []
        for k in (
            "stamp_ns",
            "distance_m",
            "speed_mps",
            "road_type",
            "lighting",
            "segment_index",
            "gnss_fix",
            "latitude_deg",
            "longitude_deg",
        )
    }
    dev: dict[str, dict[str, list[Sequence[float]] | str]] = {}
    for _, message in LogReader(path).messages([topic]):
        m = decode(message.data)
        cols["stamp_ns"].append(message.publish_time)
        for key in list(cols)[1:]:
            cols[key].append(getattr(m, key))
        for smp in m.samples:
            d = dev.setdefault(smp.device, {"topic": smp.topic, "true_ns": [], "sequence": [], "distance_m": []})
            for key in ("true_ns", "sequence", "distance_m"):
                d[key].append(getattr(smp, key))  # type: ignore[union-attr]
    devices = {
        name: DeviceTruth(
            str(d["topic"]),
            _cat(d["true_ns"], np.int64),  # type: ignore[arg-type]
            _cat(d["sequence"], np.int64),  # type: ignore[arg-type]
            _cat(d["distance_m"], np.float64),  # type: ignore[arg-type]
        )
        for name, d in dev.items()
    }
    return Truth(
        np.asarray(cols["stamp_ns"], dtype=np.int64),
        np.asarray(cols["distance_m"], dtype=np.float64),
        np.asarray(cols["speed_mps"], dtype=np.float64),
        [str(v) for v in cols["road_type"]],
        [str(v) for v in cols["lighting"]],
        np.asarray(cols["segment_index"], dtype=np.int64),
        [str(v) for v in cols["gnss_fix"]],
        np.asarray(cols["latitude_deg"], dtype=np.float64),
        np.asarray(cols["longitude_deg"], dtype=np.float64),
        devices,
    )


def _cat(parts: Iterable[Sequence[float]], dtype: type) -> npt.NDArray[np.generic]:
    arrays: list[npt.NDArray[np.generic]] = [np.asarray(p, dtype=dtype) for p in parts]
    return np.concatenate(arrays) if arrays else np.zeros(0, dtype=dtype)
