"""Fake tire MCU on CAN: frames at the device's timing onto a python-can bus or a fake slcan adapter.

:class:`FakeCanTire` samples a signal on a true time grid, runs the device counter from it
(offset, drift, resets), encodes frames with the same :class:`CanTireLayout` the driver
decodes (so with the DBC through cantools), injects faults and sends each frame after its
last sample plus a random latency. It sends through a :class:`BusSink` (any python-can
bus: ``virtual`` in-process, ``udp_multicast`` or socketcan/vcan across processes) or a
:class:`SlcanAdapter`, a Lawicel ASCII adapter on a pseudo-terminal read by python-can's own
``slcan`` interface. Everything it sent, and whether it got out, goes into the report.
"""

from __future__ import annotations

import math
import random
import threading
import time
from dataclasses import asdict, dataclass, field

import can
import numpy as np

from sovkit.drivers.tire.can_protocol import CAN_ERR_BUSOFF, CanTireLayout
from sovkit.sim.fakes.can_sinks import BusSink, CanSink, SlcanAdapter, lawicel_line
from sovkit.sim.fakes.timing import sleep_until
from sovkit.sim.fakes.tire import SignalFn, TireReport, to_counts, wheel_signal
from sovkit.timebase import HOST, now_ns

__all__ = ["BusSink", "CanFaults", "CanSink", "FakeCanReport", "FakeCanTire", "SlcanAdapter", "lawicel_line"]

UNKNOWN_ID = 0x123  # the id of injected foreign frames
CAN_ERR_CRTL = 0x04  # controller problem error class (linux/can/error.h)


@dataclass
class CanFaults:
    """Faults to inject; every count refers to tire frames."""

    drop_every: int = 0  # never send every Nth frame
    bad_dlc_every: int = 0  # send every Nth frame short (wrong DLC) instead: 2 bytes, FD: one length code
    unknown_every: int = 0  # a foreign frame (id 0x123) before every Nth frame
    error_every: int = 0  # an error frame before every Nth frame (bus sinks only)
    bus_off_at: float | None = None  # seconds after start: one bus-off error frame (bus sinks)
    jitter_ms: float = 0.0  # extra latency, uniform in [0, jitter_ms]
    drift_ppm: float = 0.0  # device clock runs fast by this much
    counter_start: int = 0  # device counter (raw ticks) at start, to test the wrap
    reset_at: float | None = None  # seconds after start: device reboots (counter restarts)
    unplug_at: float | None = None  # seconds after start: adapter pulled (slcan only)
    stall_at: float | None = None  # seconds after start: frames due in the next stall_for s reach
    stall_for: float = 1.0  # the bus in one burst at its end (a host stall, a busy USB hub)
    unplug_for: float = 1.0


@dataclass(kw_only=True)
class FakeCanReport(TireReport):
    """A CAN tire's report: its message and the CAN faults."""

    message: str
    frame_id: int
    frames_bad_dlc: list[int] = field(default_factory=list)  # sent short, and they got out
    unknown_frames: int = 0
    error_frames: int = 0
    host_commands: list[str] = field(default_factory=list)  # what the host told an slcan adapter
    adapter_overflows: int = 0  # frames an slcan adapter dropped whole: its FIFO was full (host behind)
    adapter_bytes_lost: int = 0  # bytes still in its FIFO when its cable was pulled


class FakeCanTire:
    """Stream a tire MCU's CAN frames into ``sink`` in real time."""

    def __init__(
        self,
        sink: CanSink,
        layout: CanTireLayout,
        *,
        rate: float = 500.0,
        frame_samples: int | None = None,
        faults: CanFaults | None = None,
        signal: SignalFn | None = None,
        seed: int = 0,
        brs: bool = True,
    ) -> None:
        self.sink = sink
        self.layout = layout
        self.rate = rate
        self.n = frame_samples or layout.slots
        if not 1 <= self.n <= layout.slots:
            raise ValueError(f"{layout.message.name} holds 1..{layout.slots} samples per frame, not {self.n}")
        self.faults = faults or CanFaults()
        self.signal = signal or wheel_signal(seed=seed)
        self.rng = random.Random(seed)
        self.brs = brs
        lengths = [n for n in can.util.CAN_FD_DLC if n < layout.length]
        self.bad_length = layout.length - 2 if layout.length <= 8 else lengths[-1]  # FD: a valid, wrong length
        self.stop_event = threading.Event()
        self.started = threading.Event()
        self.start_ns: int | None = None  # host ns of run()'s start: signal times are relative to it
        self.report = FakeCanReport(
            rate=rate,
            frame_samples=self.n,
            message=layout.message.name,
            frame_id=layout.frame_id,
            faults=asdict(self.faults),
            timebase_anchor_realtime_ns=HOST.anchor_realtime_ns,
            timebase_anchor_monotonic_ns=HOST.anchor_monotonic_ns,
        )

    def _message(self, data: bytes, arbitration_id: int | None = None) -> can.Message:
        lay = self.layout
        return can.Message(
            arbitration_id=lay.frame_id if arbitration_id is None else arbitration_id,
            is_extended_id=lay.is_extended if arbitration_id is None else False,
            is_fd=lay.is_fd,
            bitrate_switch=lay.is_fd and self.brs,
            data=data,
        )

    def run(self, seconds: float | None = None) -> FakeCanReport:
        """Open the sink, stream until ``seconds`` or :meth:`stop`, close it."""
        f, rep, lay, sink = self.faults, self.report, self.layout, self.sink
        sink.open()
        self.start_ns = start = now_ns()
        self.started.set()
        period_ns = 1e9 / self.rate
        period_raw = round(period_ns / lay.period_tick_ns) if lay.period_tick_ns else None
        epoch, counter0 = start, f.counter_start
        at = {
            k: None if v is None else start + int(v * 1e9)
            for k, v in (("reset", f.reset_at), ("unplug", f.unplug_at), ("bus_off", f.bus_off_at))
        }
        stall = (
            None
            if f.stall_at is None
            else (start + int(f.stall_at * 1e9), start + int((f.stall_at + f.stall_for) * 1e9))
        )
        replug_ns: int | None = None
        end_ns = None if seconds is None else start + int(seconds * 1e9)
        last_send, k = start, 0
        try:
            while not self.stop_event.is_set():
                t = start + (k * self.n + np.arange(self.n, dtype=np.float64)) * period_ns
                t_last = int(t[-1])
                if end_ns is not None and t_last > end_ns:
                    break
                if at["reset"] is not None and t[0] >= at["reset"]:
                    rep.resets.append(int(at["reset"]))
                    epoch, counter0, at["reset"] = int(at["reset"]), 0, None
                latency = self.rng.uniform(0, f.jitter_ms * 1e6) if f.jitter_ms else 0.0
                send_at = max(last_send, t_last + int(latency))
                if stall is not None and stall[0] <= send_at < stall[1]:
                    send_at = stall[1]  # held back: everything goes out at the end of the stall
                ticks = counter0 + math.floor((t[0] - epoch) * (1 + f.drift_ppm * 1e-6) / lay.time_tick_ns)
                counts = to_counts(self.signal(np.asarray((t - start) / 1e9, dtype=np.float64)))
                data = lay.encode(ticks, period_raw, counts)
                dropped = bool(f.drop_every and k % f.drop_every == f.drop_every - 1)
                bad = bool(not dropped and f.bad_dlc_every and k % f.bad_dlc_every == f.bad_dlc_every - 1)
                if at["unplug"] is not None and send_at >= at["unplug"]:
                    sink.unplug()
                    replug_ns, at["unplug"] = send_at + int(f.unplug_for * 1e9), None
                    rep.unplugs.append([send_at, replug_ns])
                if replug_ns is not None and send_at >= replug_ns:
                    sink.plug()
                    replug_ns = None
                msg = self._message(data[: self.bad_length] if bad else data)
                sink.poll()
                ready = sink.ready()
                self._sleep_until(send_at)  # everything is prepared: send on time
                last_send = send_at
                ok = False
                if bad:
                    if ready and sink.send(msg):
                        rep.frames_bad_dlc.append(k)  # only those that reached the host
                elif not dropped:
                    ok = ready and sink.send(msg)
                    if not ok:
                        rep.frames_undelivered.append(k)
                else:
                    rep.frames_dropped.append(k)
                rep.written_ns.append(now_ns())
                self._extras(k, send_at, at)
                rep.frames += 1
                rep.frames_delivered += ok
                rep.true_ns.extend(int(x) for x in t)
                rep.counts.extend(counts.tolist())
                rep.delivered.extend([ok] * self.n)
                k += 1
            self._linger(0.2)
        finally:
            sink.close()
            rep.host_commands = list(getattr(sink, "commands", []))
            rep.adapter_overflows = int(getattr(sink, "frames_overflowed", 0))
            rep.adapter_bytes_lost = int(getattr(sink, "bytes_lost", 0))
        return rep

    def _extras(self, k: int, send_at: int, at: dict[str, int | None]) -> None:
        """Foreign and error frames injected before frame ``k``."""
        f, rep, sink = self.faults, self.report, self.sink
        if f.unknown_every and k % f.unknown_every == 0 and k:
            rep.unknown_frames += sink.send(self._message(bytes(range(8)), UNKNOWN_ID))
        is_bus = isinstance(sink, BusSink)
        if is_bus and f.error_every and k % f.error_every == 0 and k:
            err = can.Message(arbitration_id=CAN_ERR_CRTL, is_error_frame=True, is_extended_id=False, data=bytes(8))
            rep.error_frames += sink.send(err)
        if is_bus and at["bus_off"] is not None and send_at >= at["bus_off"]:
            at["bus_off"] = None
            err = can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, is_extended_id=False, data=bytes(8))
            rep.error_frames += sink.send(err)

    def _linger(self, seconds: float) -> None:
        """Keep serving commands a moment, so the last frames are read before the cable goes."""
        end = time.monotonic() + seconds
        while time.monotonic() < end and not self.stop_event.is_set():
            self.sink.poll()
            time.sleep(0.01)

    def stop(self) -> None:
        """End :meth:`run` from another thread."""
        self.stop_event.set()

    def _sleep_until(self, t_ns: int) -> None:
        """Sleep, serving the host side, then spin: a device sends on time."""
        sleep_until(t_ns, self.stop_event, serve=self.sink.poll, max_sleep=0.02)
