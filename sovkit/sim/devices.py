"""Simulated devices for ``sov simulate``: the bytes each one sends and when the host gets them.

Each device turns the ground truth into what its real counterpart puts on the wire, with
the device's own timing: the tire MCU samples on its drifting crystal and sends frame-v1
frames, the receiver sends NMEA sentences on the UTC grid at its baud rate, the camera
exposes on its frame grid and delivers JPEGs after a transfer latency. ``events()`` yields
``(host receive ns, payload)`` in receive order; ``measured(a, b)`` gives the true times
and sequence numbers of what was measured in [a, b), for ``/sim/truth``. All times are
integer ns on the host timeline; scenario t = 0 is ``t0_ns``.
"""

from __future__ import annotations

import random
from collections.abc import Iterator
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.drivers.tire.frame import encode_frame_v1
from sovkit.sim.fakes.tire import to_counts
from sovkit.sim.scenario import Latency, Scenario, Tire
from sovkit.sim.world.gnss import GnssTrajectory
from sovkit.sim.world.nmea import epoch_sentences
from sovkit.sim.world.render import FrameRenderer
from sovkit.sim.world.route import Route
from sovkit.sim.world.tire import TireSignal
from sovkit.sim.world.vehicle import SpeedProfile

I64 = npt.NDArray[np.int64]
GNSS_SENTENCES = ("GGA", "RMC", "VTG", "GST", "ZDA")  # what a typical RTK receiver sends per epoch
CAMERA_PHASE = 0.41  # exposures at t0 + (k + CAMERA_PHASE) / fps (off the other devices' grids)
USB_BAUD = 921_600


@dataclass(frozen=True)
class Measured:
    """True times and MCAP sequence numbers of measurements in an interval."""

    true_ns: I64
    sequence: I64


def _latency(rng: random.Random, lat: Latency) -> int:
    ms = lat.base_ms + rng.uniform(0.0, lat.jitter_ms)
    if lat.spike_prob and rng.random() < lat.spike_prob:
        ms += rng.expovariate(1.0 / lat.spike_ms) if lat.spike_ms else 0.0
    return round(ms * 1e6)


class TireDevice:
    """The tire MCU: samples on its own clock (offset, drift, optional reboot), frame-v1 out."""

    def __init__(self, scenario: Scenario, tire: Tire, signal: TireSignal, t0_ns: int, end_ns: int) -> None:
        self.tire, self.signal, self.t0 = tire, signal, t0_ns
        clock = tire.clock
        self.period_us = round(1e6 / tire.rate)
        self.period_ns = self.period_us * 1000 / (1 + clock.drift_ppm * 1e-6)  # true spacing
        self.n = tire.frame_samples
        first = t0_ns + round(self.period_ns / 3)
        self.segments: list[tuple[int, int, int]] = []  # (first true ns, first sample index, samples)
        if clock.reset_at is None or t0_ns + clock.reset_at * 1e9 >= end_ns:
            self.segments.append((first, 0, self._count(first, end_ns)))
        else:
            reset = t0_ns + round(clock.reset_at * 1e9)
            n0 = self._count(first, reset)
            again = reset + round(clock.reset_gap * 1e9)
            self.segments += [(first, 0, n0), (again, n0, self._count(again, end_ns))]
        self.rng = random.Random(scenario.seed * 7919 + 1)
        self.topic = f"/tire/{tire.wheel}/accel"
        self._counter0 = clock.counter_start_us  # 0 after a reboot

    def _count(self, first: int, end: int) -> int:
        return max(0, int((end - first) // self.period_ns) + 1) // self.n * self.n

    def measured(self, a: int, b: int) -> Measured:
        """Samples with a true time in [a, b)."""
        times, seqs = [], []
        for first, index0, count in self.segments:
            lo = max(0, int(np.ceil((a - first) / self.period_ns)))
            hi = min(count, int(np.ceil((b - first) / self.period_ns)))
            if hi > lo:
                k = np.arange(lo, hi)
                times.append(first + np.rint(k * self.period_ns).astype(np.int64))
                seqs.append(index0 + k)
        if not times:
            return Measured(np.zeros(0, np.int64), np.zeros(0, np.int64))
        return Measured(np.concatenate(times), np.concatenate(seqs))

    def encode(self, k: int, counts: npt.NDArray[np.int16]) -> tuple[Any, int]:
        """The frame starting at segment sample ``k``, and its transfer time (ns)."""
        t_us = (self._counter0 + k * self.period_us) & 0xFFFFFFFF
        data = encode_frame_v1(k // self.n, t_us, self.period_us, counts)
        return data, round(len(data) * 10 / USB_BAUD * 1e9)

    def events(self) -> Iterator[tuple[int, Any]]:
        """(receive ns, frame bytes or CAN message) for every frame, in receive order."""
        last = 0
        for segment, (first, _, count) in enumerate(self.segments):
            self._counter0 = self.tire.clock.counter_start_us if segment == 0 else 0  # a reboot restarts it
            per_block = max(self.n, (round(0.2 * self.tire.rate) // self.n) * self.n)
            for start in range(0, count, per_block):
                k = np.arange(start, min(count, start + per_block))
                true_ns = first + np.rint(k * self.period_ns).astype(np.int64)
                counts = to_counts(self.signal.accel((true_ns - self.t0) / 1e9))
                for j in range(0, len(k), self.n):
                    frame, transfer = self.encode(int(k[j]), counts[j : j + self.n])
                    sent = int(true_ns[j + self.n - 1]) + _latency(self.rng, self.tire.latency)
                    last = max(last, sent) + transfer
                    yield last, frame


class CanTireDevice(TireDevice):
    """The same MCU on CAN: frames in the DBC layout of the rig's ``tire-can`` device (python-can)."""

    def __init__(
        self, scenario: Scenario, tire: Tire, signal: TireSignal, t0_ns: int, end_ns: int, *, layout: Any, bitrate: int
    ) -> None:
        self.layout, self.bitrate = layout, bitrate
        super().__init__(
            scenario, replace(tire, frame_samples=min(tire.frame_samples, layout.slots)), signal, t0_ns, end_ns
        )

    def encode(self, k: int, counts: npt.NDArray[np.int16]) -> tuple[Any, int]:
        """A python-can message as the fake CAN tire sends it, and its time on the bus."""
        import can  # the 'can' extra

        lay = self.layout
        start_raw = self._counter0 * 1000 // lay.time_tick_ns
        ticks = start_raw + k * self.period_us * 1000 // lay.time_tick_ns
        period_raw = round(self.period_us * 1000 / lay.period_tick_ns) if lay.period_tick_ns else None
        data = lay.encode(ticks, period_raw, counts)
        msg = can.Message(
            arbitration_id=lay.frame_id,
            is_extended_id=lay.is_extended,
            is_fd=lay.is_fd,
            bitrate_switch=lay.is_fd,
            data=data,
        )
        return msg, round((64 + 8 * len(data)) / self.bitrate * 1e9)


class GnssDevice:
    """The RTK receiver: one burst of NMEA sentences per epoch, each arriving at the baud rate."""

    def __init__(self, scenario: Scenario, trajectory: GnssTrajectory, end_ns: int) -> None:
        self.g, self.traj, self.end = scenario.gnss, trajectory, end_ns
        self.rng = random.Random(scenario.seed * 7919 + 2)
        self.topic = "/gnss/fix"

    def measured(self, a: int, b: int) -> Measured:
        """Epochs with a UTC time in [a, b) (sequence = epoch number from scenario t = 0)."""
        p, k0 = self.traj.period_ns, self.traj.k_origin
        lo, hi = max(0, -(-a // p) - k0), -(-min(b, self.end) // p) - k0
        k = np.arange(lo, max(lo, hi), dtype=np.int64)
        return Measured((k0 + k) * p, k)

    def events(self) -> Iterator[tuple[int, bytes]]:
        """(receive ns, one sentence) in receive order."""
        last, k = 0, 0
        byte_ns = 10 / self.g.baud * 1e9
        while (utc := self.traj.epoch_utc(k)) <= self.end:
            epoch, _ = self.traj.epoch(k)
            data = epoch_sentences(epoch, "GN", GNSS_SENTENCES)
            at = max(last, utc + round((self.g.latency_ms + self.rng.uniform(0, self.g.jitter_ms)) * 1e6))
            for line in data.splitlines(keepends=True):
                at += round(len(line) * byte_ns)
                yield at, line
            last = at
            k += 1


class CameraDevice:
    """The camera: exposures on its frame grid, JPEG delivered after a transfer latency."""

    def __init__(
        self, scenario: Scenario, renderer: FrameRenderer, profile: SpeedProfile, t0_ns: int, end_ns: int
    ) -> None:
        self.cam, self.renderer, self.profile = scenario.camera, renderer, profile
        self.route = Route(scenario)
        self.t0, self.end = t0_ns, end_ns
        self.period = 1e9 / self.cam.fps
        self.first = t0_ns + round(CAMERA_PHASE * self.period)
        self.rng = random.Random(scenario.seed * 7919 + 3)
        self.topic = f"/camera/{self.cam.device}/image/compressed"
        self.frames = max(0, int((end_ns - self.first) // self.period) + 1)

    def measured(self, a: int, b: int) -> Measured:
        """Exposures in [a, b) (sequence = frame number)."""
        lo = max(0, int(np.ceil((a - self.first) / self.period)))
        hi = min(self.frames, int(np.ceil((b - self.first) / self.period)))
        k = np.arange(lo, max(lo, hi), dtype=np.int64)
        return Measured(self.t0 + np.rint((k + CAMERA_PHASE) * self.period).astype(np.int64), k)

    def lighting(self, s: float) -> str:
        """Lighting of the segment under the reference point."""
        return self.route.segment(int(self.route.locate(s)[0])).lighting

    def events(self) -> Iterator[tuple[int, tuple[bytes, int, int]]]:
        """(receive ns, (jpeg, frame number, exposure ns)) in receive order."""
        last = 0
        for k in range(self.frames):
            true_ns = self.t0 + round((k + CAMERA_PHASE) * self.period)
            s = float(self.profile.distance((true_ns - self.t0) / 1e9))
            jpeg = self.renderer.jpeg(self.renderer.render(s, self.lighting(s)))
            at = true_ns + round((self.cam.latency_ms + self.rng.uniform(0, self.cam.jitter_ms)) * 1e6)
            last = max(last, at)
            yield last, (jpeg, k, true_ns)
