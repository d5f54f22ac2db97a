"""A fake tire MCU: streams frame-v1 (or ascii) through a pty at the device's timing.

Every sample has a true measurement time on the host timeline; the device counter runs
from it with an offset, a drift in ppm and optional resets, and frames leave the device
after their last sample plus a random latency. Faults (dropped and corrupted frames,
garbage, unplugging) are injected on request and all of it goes into the report.
"""

from __future__ import annotations

import json
import math
import random
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.drivers.tire.adxl375 import COUNT_MAX, G0, LSB_G
from sovkit.drivers.tire.frame import encode_frame_v1
from sovkit.sim.fakes.pty import PtyLink
from sovkit.sim.fakes.timing import sleep_until
from sovkit.timebase import HOST, now_ns

SignalFn = Callable[[npt.NDArray[np.float64]], npt.NDArray[np.float64]]  # t [s] -> accel [n,3] m/s²


@dataclass
class TireFaults:
    """Faults to inject; every count refers to frames."""

    drop_every: int = 0  # drop every Nth frame (0: never)
    corrupt_every: int = 0  # flip one payload byte of every Nth frame
    garbage_every: int = 0  # random bytes before every Nth frame
    jitter_ms: float = 0.0  # extra latency, uniform in [0, jitter_ms]
    drift_ppm: float = 0.0  # device clock runs fast by this much
    counter_start_us: int = 0  # device counter at start (near 2**32 to test the wrap)
    reset_at: float | None = None  # seconds after start: device reboots (seq, counter restart)
    reset_count: int = 1  # reboots from reset_at on (a brown-out loop), reset_every apart
    reset_every: float = 0.2
    corrupt_time_every: int = 0  # ascii: a '9' before the counter of every Nth frame's first line
    unplug_at: float | None = None  # seconds after start: cable pulled
    unplug_for: float = 1.0


def wheel_signal(speed: float = 10.0, radius: float = 0.3, seed: int = 0) -> SignalFn:
    """A simple rotating in-tire accelerometer: centripetal + rotating gravity + noise."""
    rng = np.random.default_rng(seed)
    omega = speed / radius

    def signal(t: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        phase = omega * t
        radial = omega**2 * radius * 0.95 + G0 * np.cos(phase)
        tangential = G0 * np.sin(phase)
        lateral = rng.normal(0.0, 2.0, len(t))
        return np.stack([radial, tangential, lateral], axis=1)

    return signal


def to_counts(accel: npt.NDArray[np.float64]) -> npt.NDArray[np.int16]:
    """m/s² -> ADXL375 counts with 49 mg quantisation and ±200 g saturation."""
    counts = np.rint(accel / (LSB_G * G0))
    return np.clip(counts, -COUNT_MAX, COUNT_MAX).astype(np.int16)


@dataclass(kw_only=True)
class TireReport:
    """What a fake tire MCU sent, on any link; written as JSON by ``--report``."""

    rate: float
    frame_samples: int
    faults: dict[str, Any]
    timebase_anchor_realtime_ns: int
    timebase_anchor_monotonic_ns: int
    frames: int = 0
    frames_delivered: int = 0
    frames_dropped: list[int] = field(default_factory=list)  # frame indices
    frames_undelivered: list[int] = field(default_factory=list)  # no reader / unplugged / adapter closed
    resets: list[int] = field(default_factory=list)  # true ns of each reset
    unplugs: list[list[int]] = field(default_factory=list)  # [unplug ns, replug ns]
    true_ns: list[int] = field(default_factory=list)  # per sample
    counts: list[list[int]] = field(default_factory=list)  # per sample [x, y, z]
    delivered: list[bool] = field(default_factory=list)  # per sample
    written_ns: list[int] = field(default_factory=list)  # per frame: when the write/send returned

    def save(self, path: str | Path) -> None:
        """Write JSON."""
        Path(path).write_text(json.dumps(asdict(self)))


@dataclass(kw_only=True)
class FakeTireReport(TireReport):
    """A serial tire's report: its line format and the serial faults."""

    format: str
    frames_corrupted: list[int] = field(default_factory=list)
    garbage_bytes: int = 0
    frames_time_corrupted: list[int] = field(default_factory=list)  # ascii counter corrupted, delivered
    send_ns: list[int] = field(default_factory=list)  # per frame: when write() was called (bytes left after it)


class FakeTire:
    """Stream a tire MCU's frames to ``link`` in real time."""

    def __init__(
        self,
        link: str | Path,
        *,
        rate: float = 500.0,
        frame_samples: int | None = None,
        fmt: str = "frame-v1",
        faults: TireFaults | None = None,
        signal: SignalFn | None = None,
        seed: int = 0,
        settle_s: float = 0.2,
    ) -> None:
        self.pty = PtyLink(link)
        self.rate = rate
        self.n = frame_samples or max(1, min(64, round(rate / 100)))
        self.fmt = fmt
        self.faults = faults or TireFaults()
        self.signal = signal or wheel_signal(seed=seed)
        self.rng = random.Random(seed)
        self.settle_ns = int(settle_s * 1e9)
        self.stop_event = threading.Event()
        self.start_ns: int | None = None  # host ns of run()'s start: signal times are relative to it
        self.report = FakeTireReport(
            rate=rate,
            frame_samples=self.n,
            format=fmt,
            faults=asdict(self.faults),
            timebase_anchor_realtime_ns=HOST.anchor_realtime_ns,
            timebase_anchor_monotonic_ns=HOST.anchor_monotonic_ns,
        )

    def run(self, seconds: float | None = None) -> FakeTireReport:
        """Plug in, wait for a reader, stream until ``seconds`` or :meth:`stop`; unplug."""
        f, rep = self.faults, self.report
        self.pty.plug()
        self.start_ns = start = now_ns()
        period_ns = 1e9 / self.rate
        period_us = round(1e6 / self.rate)
        epoch, counter0, seq = start, f.counter_start_us, 0
        resets_ns = (
            []
            if f.reset_at is None
            else [start + int((f.reset_at + i * f.reset_every) * 1e9) for i in range(f.reset_count)]
        )
        unplug_ns = None if f.unplug_at is None else start + int(f.unplug_at * 1e9)
        replug_ns: int | None = None
        connected_since: int | None = None
        end_ns = None if seconds is None else start + int(seconds * 1e9)
        last_send = start
        k = 0
        t_stream = start  # sample grid starts at plug-in
        try:
            while not self.stop_event.is_set():
                t_first = t_stream + k * self.n * period_ns
                t = t_first + np.arange(self.n) * period_ns
                t_last = int(t[-1])
                if end_ns is not None and t_last > end_ns:
                    break
                if resets_ns and t_first >= resets_ns[0]:
                    rep.resets.append(resets_ns[0])
                    epoch, counter0, seq = resets_ns.pop(0), 0, 0
                latency = self.rng.uniform(0, f.jitter_ms * 1e6) if f.jitter_ms else 0.0
                send_at = max(last_send, t_last + int(latency))
                dev_us = [counter0 + math.floor((ti - epoch) * (1 + f.drift_ppm * 1e-6) / 1000) for ti in t]
                counts = to_counts(self.signal(np.asarray((t - start) / 1e9, dtype=np.float64)))
                data, corrupted, dropped = self._frame(k, seq, dev_us[0], period_us, counts)
                if unplug_ns is not None and send_at >= unplug_ns:
                    self._drain()
                    self.pty.unplug()
                    replug_ns, unplug_ns = send_at + int(f.unplug_for * 1e9), None
                    rep.unplugs.append([send_at, replug_ns])
                    connected_since = None
                if replug_ns is not None and send_at >= replug_ns:
                    self.pty.plug()
                    replug_ns = None
                present = self.pty.reader_present
                if not present:
                    connected_since = None
                elif connected_since is None:
                    connected_since = send_at
                settled = present and send_at - (connected_since or send_at) >= self.settle_ns
                self._sleep_until(send_at)  # everything is prepared: write on time
                last_send = send_at
                rep.send_ns.append(now_ns())  # later than send_at when the fake itself was not scheduled
                ok = settled and not dropped and self.pty.write(data)
                rep.written_ns.append(now_ns())
                rep.frames += 1
                if dropped:
                    rep.frames_dropped.append(k)
                elif not ok:
                    rep.frames_undelivered.append(k)
                elif corrupted:
                    rep.frames_corrupted.append(k)
                else:
                    rep.frames_delivered += 1
                good = bool(ok and not corrupted)
                rep.true_ns.extend(int(x) for x in t)
                rep.counts.extend(counts.tolist())
                rep.delivered.extend([good] * self.n)
                seq = (seq + 1) & 0xFFFF
                k += 1
            self._drain()
        finally:
            self.pty.unplug()
        return rep

    def _drain(self) -> None:
        """Give the reader time to take what was written (closing the master discards it)."""
        if self.pty.reader_present:
            time.sleep(0.15)

    def _frame(
        self, k: int, seq: int, t_us: int, period_us: int, counts: npt.NDArray[np.int16]
    ) -> tuple[bytes, bool, bool]:
        f = self.faults
        dropped = bool(f.drop_every and k % f.drop_every == f.drop_every - 1)
        corrupted = bool(not dropped and f.corrupt_every and k % f.corrupt_every == f.corrupt_every - 1)
        if self.fmt == "ascii":
            lines = [
                f"{(t_us + i * period_us) & 0xFFFFFFFF},{x},{y},{z}\n" for i, (x, y, z) in enumerate(counts.tolist())
            ]
            if f.corrupt_time_every and k % f.corrupt_time_every == f.corrupt_time_every - 1:
                lines[0] = "9" + lines[0]  # still a well-formed line: the counter is far ahead
                self.report.frames_time_corrupted.append(k)
            data = "".join(lines).encode()
            if corrupted:
                data = data.replace(b",", b";")
        else:
            data = encode_frame_v1(seq, t_us, period_us, counts)
            if corrupted:
                b = bytearray(data)
                b[12 + self.rng.randrange(len(b) - 14)] ^= 0x40
                data = bytes(b)
        if f.garbage_every and k % f.garbage_every == 0:
            junk = bytes(self.rng.choice([b for b in range(256) if b != 0xA5]) for _ in range(self.rng.randint(1, 40)))
            self.report.garbage_bytes += len(junk)
            data = junk + data
        return data, corrupted, dropped

    def stop(self) -> None:
        """End :meth:`run` from another thread."""
        self.stop_event.set()

    def _sleep_until(self, t_ns: int) -> None:
        """A device writes on time, not 0.1 ms late."""
        sleep_until(t_ns, self.stop_event)
