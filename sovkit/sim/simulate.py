"""``sov simulate``: a whole drive written as fast as the CPU allows, through the real protocols.

The simulated devices produce what a real rig puts on its links (tire frame-v1 frames or
CAN frames, NMEA sentences, JPEG frames) with simulated host receive times. The recorder's
own drivers are built from the simulated rig (never opened), and their sans-I/O protocol
objects (``TireSerialProtocol``, ``TireCanProtocol``, ``NmeaProtocol``, ``CameraRecords``)
decode it into one :class:`LogWriter`, with the recorder's session metadata, attachments,
diagnostics (the drivers' own ``stats()``) and summary. Topics, schemas, encodings and
counters are therefore those of a real recording by construction; ``/sim/truth`` is added
and the scenario is attached to the log.

A scenario simulated again gives the same log, byte for byte: scenario t = 0 is
``DEFAULT_T0_NS`` unless the scenario or the caller pins another time (``sov simulate
--t0-ns now`` stamps the wall clock), chunks are flushed on the simulated timeline, the
session metadata describes the simulated timeline instead of this host's clock, and the
scenario is named by its file name only (its text is attached). So the log's sha256, and
the dataset splits hashed from it, do not change when a drive is simulated again.
"""

from __future__ import annotations

import heapq
import json
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.diagnostics import SPEC as DIAG_SPEC
from sovkit.acquisition.diagnostics import diagnostics_record
from sovkit.acquisition.metadata import SESSION_METADATA, SUMMARY_METADATA, session_metadata, summary_metadata
from sovkit.acquisition.session import SessionWriter
from sovkit.acquisition.writer import LogWriter
from sovkit.drivers.registry import driver_class
from sovkit.errors import ConfigError
from sovkit.record import Record, TopicSpec
from sovkit.sim.devices import CameraDevice, CanTireDevice, GnssDevice, TireDevice
from sovkit.sim.rig import link_calibration, sim_rig
from sovkit.sim.scenario import Scenario
from sovkit.sim.truth import PERIOD_NS as TRUTH_PERIOD_NS
from sovkit.sim.truth import SPEC as TRUTH_SPEC
from sovkit.sim.truth import TruthStream
from sovkit.sim.world.gnss import GnssTrajectory
from sovkit.sim.world.render import FrameRenderer
from sovkit.sim.world.road import RoadSurface
from sovkit.sim.world.tire import TireSignal
from sovkit.sim.world.vehicle import SpeedProfile

SIM_METADATA = "sov_sim"
DEFAULT_T0_NS = 1_797_000_000_000_000_000  # 2026-12-11 14:40:00 UTC: scenario t = 0 when nothing pins it
SIM_HOST = "simulated"  # the session metadata's host: a simulated drive does not depend on the machine
POLL_NS = 100_000_000  # like the NMEA driver's housekeeping timer
DIAG_NS = 1_000_000_000


@dataclass
class SimResult:
    """What one simulation wrote."""

    path: Path
    messages: int
    drive_seconds: float
    wall_seconds: float
    t0_ns: int
    frames: int = 0
    tire_samples: int = 0
    epochs: int = 0
    timings: dict[str, float] = field(default_factory=dict)  # wall seconds per stage


class _Timer:
    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def timed(self, name: str, gen: Iterator[Any]) -> Iterator[Any]:
        it = iter(gen)
        while True:
            t = time.perf_counter()
            try:
                item = next(it)
            except StopIteration:
                self.totals[name] = self.totals.get(name, 0.0) + time.perf_counter() - t
                return
            self.totals[name] = self.totals.get(name, 0.0) + time.perf_counter() - t
            yield item


def _tagged(gen: Iterator[tuple[int, Any]], prio: int, tag: str) -> Iterator[tuple[int, int, int, str, Any]]:
    for n, (t, payload) in enumerate(gen):
        yield t, prio, n, tag, payload


def _ticks(t0: int, end: int, period: int) -> Iterator[tuple[int, None]]:
    t = t0 + period
    while t <= end:
        yield t, None
        t += period


class Simulation:
    """One simulated drive from ``scenario``, written to ``out``."""

    def __init__(
        self,
        scenario: Scenario,
        out: str | Path,
        *,
        scenario_text: str = "",
        scenario_path: str = "scenario.yaml",
        duration: float | None = None,
        t0_ns: int | None = None,
        split_bytes: int = 0,
        split_seconds: float = 0.0,
    ) -> None:
        self.scenario = scenario
        self.split_bytes, self.split_seconds = split_bytes, split_seconds
        self.out = Path(out)
        self.scenario_text = scenario_text
        self.profile = SpeedProfile(scenario.speed)
        self.drive_s = self.profile.period if duration is None else duration
        if not 0 < self.drive_s <= 86_400:
            raise ConfigError(f"--duration {self.drive_s}: expected 0..86400 s")
        t0 = t0_ns if t0_ns is not None else scenario.t0_ns
        self.t0 = t0 if t0 is not None else DEFAULT_T0_NS
        self.end = self.t0 + round(self.drive_s * 1e9)
        self.rig_data = sim_rig(
            scenario, {}, Path(scenario_path).name, calibration=link_calibration(scenario, transfer=True)
        )
        self.rig = parse_rig(self.rig_data, "<simulated rig>")
        self.drivers = {name: driver_class(cfg.kind)(name, cfg) for name, cfg in self.rig.devices.items()}
        self.surface = RoadSurface(scenario)
        self.tires: list[tuple[Any, TireDevice, Any]] = []
        for tire in scenario.tires:
            signal = TireSignal(scenario, tire, self.surface, self.profile)
            cfg = self.rig.devices[tire.device]
            device = (
                CanTireDevice(scenario, tire, signal, self.t0, self.end, layout=cfg.layout(), bitrate=cfg.bitrate)
                if tire.link == "can"
                else TireDevice(scenario, tire, signal, self.t0, self.end)
            )
            self.tires.append((tire, device, self.drivers[tire.device].protocol))
        g, cam = scenario.gnss, scenario.camera
        self.gnss_traj = GnssTrajectory(scenario, self.profile, self.t0)
        self.gnss = GnssDevice(scenario, self.gnss_traj, self.end)
        self.nmea = self.drivers[g.device].protocol
        self.renderer = FrameRenderer(scenario, self.surface, cam.width, cam.height)
        self.camera = CameraDevice(scenario, self.renderer, self.profile, self.t0, self.end)
        self.images = self.drivers[cam.device].records[""]
        measuring: dict[str, Any] = {tire.device: dev for tire, dev, _ in self.tires}
        measuring.update({g.device: self.gnss, cam.device: self.camera})
        self.truth = TruthStream(
            profile=self.profile,
            route=self.surface.route,
            gnss=self.gnss_traj,
            devices=measuring,
            t0_ns=self.t0,
            end_ns=self.end,
        )
        self.bytes: dict[str, int] = {}

    def stats(self) -> dict[str, dict[str, Any]]:
        """Per-device counters: the real drivers' ``stats()`` (their links never opened count zero)."""
        out = {name: dict(d.stats()) for name, d in self.drivers.items()}
        for name, n in self.bytes.items():
            if "bytes" in out[name]:
                out[name]["bytes"] = n
        return out

    def run(self, progress: Callable[[float], None] | None = None) -> SimResult:
        """Generate, decode and write the whole drive; returns counts and stage timings."""
        wall0 = time.perf_counter()
        timer = _Timer()
        o = self.rig.output
        writer = SessionWriter(
            self.out,
            self.t0,
            compression=o.compression,
            chunk_size=o.chunk_size,
            flush_seconds=o.flush_seconds,
            split_bytes=self.split_bytes,
            split_seconds=self.split_seconds,
            grace_ns=int((max(float(getattr(c, "hold_seconds", 0.0)) for c in self.rig.devices.values()) + 1) * 1e9),
            on_open=lambda w, _t: self._start(w),
        )
        for spec in self._specs():
            writer.register(spec)
        try:
            streams = [
                _tagged(timer.timed(f"tire {t.device}", dev.events()), i, t.device)
                for i, (t, dev, _) in enumerate(self.tires)
            ]
            streams += [
                _tagged(timer.timed("gnss", self.gnss.events()), 10, "gnss"),
                _tagged(timer.timed("camera", self.camera.events()), 11, "camera"),
                _tagged(timer.timed("truth", self.truth.events()), 12, "truth"),
                _tagged(_ticks(self.t0, self.end, POLL_NS), 13, "poll"),
            ]
            protocols = {t.device: p for t, _, p in self.tires}
            previous: dict[str, dict[str, Any]] = {}
            diag_seq, next_diag = 0, self.t0 + DIAG_NS
            for t, _, _, tag, payload in heapq.merge(*streams):
                if t > self.end:
                    break
                if tag == "camera":
                    jpeg, seq, stamp = payload
                    records = self.images.frame(jpeg, seq, stamp, t)
                elif tag == "truth":
                    records = [payload]
                elif tag == "poll":
                    records = self.nmea.poll(t)
                    if t >= next_diag:
                        stats = self.stats()
                        records.append(diagnostics_record(t, stats, previous, diag_seq))
                        previous, diag_seq, next_diag = stats, diag_seq + 1, next_diag + DIAG_NS
                        if progress is not None:
                            progress((t - self.t0) / 1e9)
                else:
                    self.bytes[tag] = self.bytes.get(tag, 0) + len(
                        payload if isinstance(payload, bytes) else payload.data
                    )
                    proto = protocols.get(tag)
                    records = proto.feed(payload, t) if proto is not None else self.nmea.feed(payload, t)
                if records:
                    writer.write_many(records)
                    writer.tick(t)  # cuts and flushes on the simulated timeline: the same chunks every run
            tail: list[Record] = []
            for _, _, proto in self.tires:
                tail += proto.flush(self.end)
            tail += self.nmea.flush(self.end)
            writer.write_many(tail)
            stats = self.stats()
            writer.write_many([diagnostics_record(self.end, stats, previous, diag_seq)])
            writer.finish([(SUMMARY_METADATA, summary_metadata(self.t0, self.end, "end of scenario", stats))])
        except BaseException:
            writer.abort()
            raise
        tire_samples = sum(int(p.stats()["samples"]) for _, _, p in self.tires)  # serial and CAN alike
        return SimResult(
            self.out,
            writer.messages,
            self.drive_s,
            time.perf_counter() - wall0,
            self.t0,
            self.images.frames,
            tire_samples,
            self.nmea.epochs,
            timer.totals,
        )

    def _start(self, writer: LogWriter) -> None:
        sc = self.scenario
        session = session_metadata(self.rig, self.t0)
        session.update(  # the simulated timeline, not this host's clock: the same metadata every run
            timebase="simulated: host time = t0_ns + scenario time",
            timebase_anchor_realtime_ns=str(self.t0),
            timebase_anchor_monotonic_ns="0",
            host=SIM_HOST,
        )
        writer.add_metadata(SESSION_METADATA, session)
        rig_text = yaml.safe_dump(self.rig_data, sort_keys=False)
        writer.add_attachment("rig.yaml", "application/yaml", rig_text.encode(), self.t0)
        for d in self.drivers.values():  # as the recorder does: files a driver's data depends on (DBC)
            attachments = getattr(d, "attachments", None)
            for name, media_type, data in attachments() if attachments is not None else ():
                writer.add_attachment(name, media_type, data, self.t0)
        if self.scenario_text:
            writer.add_attachment("scenario.yaml", "application/yaml", self.scenario_text.encode(), self.t0)
        tire_info = {
            t.device: {
                "wheel": t.wheel,
                "phase_deg": t.phase_deg,
                "rate": t.rate,
                "drift_ppm": t.clock.drift_ppm,
                "counter_start_us": t.clock.counter_start_us,
                "reset_at": t.clock.reset_at,
            }
            for t in sc.tires
        }
        writer.add_metadata(
            SIM_METADATA,
            {
                "scenario": sc.scenario,
                "seed": str(sc.seed),
                "t0_ns": str(self.t0),
                "end_ns": str(self.end),
                "drive_seconds": str(self.drive_s),
                "truth_topic": TRUTH_SPEC.topic,
                "truth_period_ns": str(TRUTH_PERIOD_NS),
                "wheel_radius_m": str(sc.vehicle.wheel_radius),
                "tires": json.dumps(tire_info),
                "geometry": json.dumps(self.rig_data["geometry"]),
            },
        )

    def _specs(self) -> list[TopicSpec]:
        specs = [spec for _, _, proto in self.tires for spec in proto.describe()]
        return [*specs, *self.nmea.describe(), *self.images.describe(), DIAG_SPEC, TRUTH_SPEC]
