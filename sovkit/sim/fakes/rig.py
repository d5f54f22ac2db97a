"""Every fake device of a scenario, in real time, from one ground truth: hardware in the loop.

:class:`FakeRig` pins the scenario's ``t0_ns`` (host time of scenario t = 0) and writes that
scenario next to the rig, then runs

* each serial tire as :class:`sovkit.sim.fakes.tire.FakeTire` on a pty, its signal the
  scenario's rotating-tire model evaluated at the fake's true sample times;
* each CAN tire as :class:`sovkit.sim.fakes.can.FakeCanTire` behind a fake slcan adapter on
  a pty (``interface: slcan``), the same model;
* the RTK receiver as :class:`sovkit.sim.fakes.gnss.FakeGnss` on a pty, its trajectory the
  scenario's antenna path and commanded fix quality (the fake adds its RTK noise);
* the camera as ``backend: fake, device: sim:<pinned scenario>`` in the written rig: the
  recorder's own camera driver renders the road (:mod:`sovkit.sim.fakes.camera`) with the
  same t0, so all devices agree on where the car is.

The rig file is written once every link exists, so ``sov record RIG.yaml`` can start as
soon as it appears. A background thread builds road tiles ahead of the tires.
"""

from __future__ import annotations

import math
import os
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from sovkit.acquisition.config import parse_rig
from sovkit.errors import ConfigError
from sovkit.sim.fakes.gnss import FakeGnss
from sovkit.sim.fakes.tire import FakeTire, TireFaults
from sovkit.sim.rig import link_calibration, sim_rig
from sovkit.sim.scenario import Scenario, Tire, load_scenario, scenario_yaml
from sovkit.sim.world.gnss import FIX_QUALITY, RECEIVER, GnssTrajectory
from sovkit.sim.world.nmea import TrajectoryPoint
from sovkit.sim.world.road import RoadSurface
from sovkit.sim.world.tire import TireSignal
from sovkit.sim.world.vehicle import SpeedProfile
from sovkit.timebase import now_ns

SignalFn = Any


class ScenarioTrajectory:
    """The scenario's antenna truth as a :class:`FakeGnss` trajectory (times from its first epoch)."""

    duration = math.inf

    def __init__(self, traj: GnssTrajectory, fake: FakeGnss | None = None) -> None:
        self.traj = traj
        self.fake = fake

    def state(self, t: float) -> TrajectoryPoint:
        """True state ``t`` s after the fake's first epoch."""
        utc0 = self.fake.utc0 if self.fake is not None and self.fake.utc0 is not None else now_ns()
        tau = (utc0 - self.traj.t0_ns) / 1e9 + t
        tr = self.traj.truth([tau])
        quality = FIX_QUALITY[self.traj.fix_mode(tau)]
        sats, hdop = RECEIVER[quality][4:6] if quality in RECEIVER else (5, 99.9)
        age = 1.0 if quality in (4, 5) else None
        return TrajectoryPoint(
            tau,
            float(tr.lat[0]),
            float(tr.lon[0]),
            float(tr.alt[0]),
            float(tr.speed[0]),
            float(tr.course_deg[0]),
            quality,
            sats,
            hdop,
            age,
        )


def tire_signal(fake: FakeTire | Any, model: TireSignal, t0_ns: int) -> SignalFn:
    """A fake's ``signal`` (seconds since its start -> m/s²) from the scenario's tire model."""

    def signal(t: Any) -> Any:
        start = fake.start_ns if fake.start_ns is not None else now_ns()
        return model.accel((start - t0_ns) / 1e9 + t)

    return signal


@dataclass
class RigRun:
    """Where things are and what ran."""

    rig_path: Path
    scenario_path: Path
    link_dir: Path
    t0_ns: int
    reports: dict[str, Any] = field(default_factory=dict)


class FakeRig:
    """Start every fake of ``scenario_path`` and write a rig for `sov record`."""

    def __init__(
        self,
        scenario_path: str | Path,
        rig_out: str | Path,
        *,
        link_dir: str | Path | None = None,
        t0_ns: int | None = None,
        lead_s: float = 1.0,
    ) -> None:
        scenario, _ = load_scenario(scenario_path)
        self.rig_out = Path(rig_out)
        t0 = t0_ns if t0_ns is not None else scenario.t0_ns
        self.t0 = t0 if t0 is not None else now_ns() + round(lead_s * 1e9)
        self.scenario: Scenario = replace(scenario, t0_ns=self.t0)
        self.link_dir = Path(link_dir) if link_dir else self.rig_out.with_name(self.rig_out.stem + "-links")
        self.link_dir.mkdir(parents=True, exist_ok=True)
        self.scenario_path = (self.link_dir / "scenario.yaml").resolve()
        self.scenario_path.write_text(scenario_yaml(self.scenario), encoding="utf-8")
        sc = self.scenario
        ports = {t.device: str((self.link_dir / t.device).resolve()) for t in sc.tires}
        ports[sc.gnss.device] = str((self.link_dir / sc.gnss.device).resolve())
        # the real-time fakes add no transfer time of their own; the pty adds ~0.1 ms
        self.rig_data = sim_rig(sc, ports, str(self.scenario_path), calibration=link_calibration(sc, transfer=False))
        self.rig_data["devices"].update(
            {
                t.device: {**self.rig_data["devices"][t.device], "options": {"sleep_after_open": 0.05}}
                for t in sc.tires
                if t.link == "can"
            }
        )
        self.rig = parse_rig(self.rig_data, str(self.rig_out))
        self.profile = SpeedProfile(sc.speed)
        self.surface = RoadSurface(sc)
        self.gnss_traj = GnssTrajectory(sc, self.profile, self.t0)
        self.fakes: dict[str, Any] = {}
        for tire in sc.tires:
            self.fakes[tire.device] = self._tire(tire, Path(ports[tire.device]))
        g = sc.gnss
        traj = ScenarioTrajectory(self.gnss_traj)
        gnss = FakeGnss(
            Path(ports[g.device]),
            rate=g.rate,
            trajectory=traj,  # type: ignore[arg-type]
            latency_ms=g.latency_ms,
            jitter_ms=g.jitter_ms,
            seed=sc.seed,
        )
        traj.fake = gnss
        self.fakes[g.device] = gnss
        self._threads: list[threading.Thread] = []
        self.stop_event = threading.Event()
        self.reports: dict[str, Any] = {}

    def _tire(self, tire: Tire, link: Path) -> Any:
        model = TireSignal(self.scenario, tire, self.surface, self.profile)
        c = tire.clock
        reset_at = None if c.reset_at is None else c.reset_at + (self.t0 - now_ns()) / 1e9
        if tire.link == "can":
            from sovkit.sim.fakes.can import CanFaults, FakeCanTire, SlcanAdapter  # python-can: the can extra

            layout = self.rig.devices[tire.device].layout()
            faults = CanFaults(
                jitter_ms=tire.latency.jitter_ms,
                drift_ppm=c.drift_ppm,
                reset_at=reset_at,
                counter_start=c.counter_start_us * 1000 // layout.time_tick_ns,
            )
            try:
                fake: Any = FakeCanTire(
                    SlcanAdapter(link),
                    layout,
                    rate=tire.rate,
                    frame_samples=min(tire.frame_samples, layout.slots),
                    faults=faults,
                )
            except ValueError as exc:
                raise ConfigError(f"tires: {tire.device}: {exc}") from exc
        else:
            faults_s = TireFaults(
                jitter_ms=tire.latency.jitter_ms,
                drift_ppm=c.drift_ppm,
                counter_start_us=c.counter_start_us,
                reset_at=reset_at,
            )
            fake = FakeTire(link, rate=tire.rate, frame_samples=tire.frame_samples, faults=faults_s)
        fake.signal = tire_signal(fake, model, self.t0)
        return fake

    # running -------------------------------------------------------------------------

    def start(self) -> None:
        """Start every fake and the tile prefetcher; returns once the rig file is written."""
        for name, fake in self.fakes.items():
            th = threading.Thread(target=self._run_one, args=(name, fake), name=f"sov-fake-{name}", daemon=True)
            th.start()
            self._threads.append(th)
        th = threading.Thread(target=self._prefetch, name="sov-fake-rig-tiles", daemon=True)
        th.start()
        self._threads.append(th)
        links = [
            Path(self.rig_data["devices"][n].get("port") or self.rig_data["devices"][n]["channel"]) for n in self.fakes
        ]
        while not all(p.exists() for p in links):
            if self.stop_event.wait(0.01) or not any(t.is_alive() for t in self._threads[:-1]):
                raise ConfigError(f"the fakes stopped before their links appeared in {self.link_dir}")
        tmp = self.rig_out.with_name(self.rig_out.name + ".tmp")
        tmp.write_text(yaml.safe_dump(self.rig_data, sort_keys=False), encoding="utf-8")
        os.replace(tmp, self.rig_out)

    def _run_one(self, name: str, fake: Any) -> None:
        self.reports[name] = fake.run()

    def _prefetch(self) -> None:
        x_wheels = [self.scenario.geometry.wheels[t.wheel].x for t in self.scenario.tires]
        while not self.stop_event.wait(0.2):
            s = float(self.profile.distance((now_ns() - self.t0) / 1e9 + 1.0))
            for x in x_wheels:
                self.surface.prefetch(s + x, ahead=1)

    def label_changes(self, until_ns: int) -> list[tuple[int, str, str]]:
        """(host ns, road type, lighting) where the vehicle enters each route segment up to ``until_ns``:
        the labels an operator gives with keys 1-6 and d/n (the simulator's /sim/truth labels the same way)."""
        ends = np.cumsum([seg.length for seg in self.scenario.route])
        t = np.arange(0.0, max((until_ns - self.t0) / 1e9, 0.0) + 0.01, 0.01)  # scenario seconds
        lap = float(ends[-1])
        s = self.profile.distance(t)
        k = np.searchsorted(ends, np.mod(s, lap), side="right")  # the segment under the reference point
        starts = np.flatnonzero(np.diff(k, prepend=-1) != 0)
        route = self.scenario.route
        segs = [route[int(k[i]) % len(route)] for i in starts.tolist()]
        return [
            (self.t0 + round(float(t[i]) * 1e9), g.road, g.lighting) for i, g in zip(starts.tolist(), segs, strict=True)
        ]

    def stop(self) -> RigRun:
        """Stop every fake (their links go away) and wait for them; returns the fakes' reports."""
        self.stop_event.set()
        for fake in self.fakes.values():
            fake.stop()
        for th in self._threads:
            th.join(timeout=5.0)
        return RigRun(self.rig_out, self.scenario_path, self.link_dir, self.t0, dict(self.reports))
