"""Sans-I/O tire telemetry over CAN: python-can ``Message`` in, records out, DBC via cantools.

:class:`CanTireLayout` says which DBC message and signals carry the samples (the packaged
``sovkit/schemas/tire.dbc`` or a user's DBC with a signal map); cantools extracts the bits,
the DBC's factor, offset and unit turn them into ADXL375 counts and device ticks.
:class:`TireCanProtocol` logs every frame raw and feeds the samples to the shared
:class:`~sovkit.drivers.tire.stream.TireSampleStream`, so CAN and serial give the same
guarantees (clock model, loss counting, resets, hold queue). Nothing here touches a bus.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import can
import cantools
import numpy as np
import numpy.typing as npt

from sovkit.clock import ClockModel
from sovkit.drivers.tire.adxl375 import G0, LSB_G, TireCalibration
from sovkit.drivers.tire.stream import TireSampleStream
from sovkit.errors import ConfigError
from sovkit.record import Record, TopicSpec
from sovkit.schemas.can_frame import frame_codec

AccelUnit = Literal["count", "g", "mg", "m/s2"]
G_PER_UNIT: dict[str, float] = {
    "count": LSB_G,
    "counts": LSB_G,
    "lsb": LSB_G,
    "g": 1.0,
    "mg": 1e-3,
    "m/s2": 1 / G0,
    "m/s^2": 1 / G0,
    "m/s²": 1 / G0,
}
NS_PER_UNIT: dict[str, int] = {"s": 1_000_000_000, "ms": 1_000_000, "us": 1000, "µs": 1000, "μs": 1000}
CAN_ERR_BUSOFF = 0x40  # error class bit of a bus-off error frame (linux/can/error.h)
log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CanSignals:
    """Which DBC message and signals hold the samples (needed with a user's own DBC).

    ``x``, ``y``, ``z`` name one signal per sample slot (a list for frames that pack
    several samples; the first slot is the first sample). ``time`` is the device time of
    the first sample; its tick comes from the DBC factor and unit (``us``, ``ms``, ``s``)
    unless ``time_tick_us`` is given, and it wraps at 2**length. ``accel_unit`` overrides
    the unit of the accel signals after the DBC factor (count = ADXL375 49 mg LSB).
    """

    message: str
    x: str | list[str]
    y: str | list[str]
    z: str | list[str]
    time: str
    count: str | None = None  # number of valid slots (default: all)
    period: str | None = None  # sample period signal (default: 1 / rate)
    accel_unit: AccelUnit | None = None
    time_tick_us: int | None = None
    period_tick_us: int | None = None


def _names(value: str | list[str]) -> list[str]:
    return [value] if isinstance(value, str) else list(value)


DEFAULT_CLASSIC = CanSignals("TireAccel", "accel_x", "accel_y", "accel_z", "t_10us")
DEFAULT_FD = CanSignals(
    "TireAccelFd",
    [f"x{i}" for i in range(9)],
    [f"y{i}" for i in range(9)],
    [f"z{i}" for i in range(9)],
    "t_us",
    count="count",
    period="period_us",
)


def packaged_dbc() -> Path:
    """Path of the DBC shipped with sovkit."""
    return Path(str(resources.files("sovkit.schemas") / "tire.dbc"))


class LayoutError(ConfigError):
    """A DBC or signal map that cannot describe tire samples (a one-line ConfigError in the CLI)."""


@dataclass(frozen=True, slots=True)
class DecodedFrame:
    """Samples of one frame: device time of the first, period (raw ticks or None), counts [n, 3]."""

    time_raw: int
    period_raw: int | None
    counts: npt.NDArray[np.float64]


class CanTireLayout:
    """A DBC message that carries tire samples, with the conversions of its signals."""

    def __init__(self, db: Any, signals: CanSignals, source: str) -> None:
        self.source = source
        self.signals = signals
        try:
            msg = db.get_message_by_name(signals.message)
        except KeyError:
            names = ", ".join(m.name for m in db.messages) or "none"
            raise LayoutError(f"signals.message {signals.message!r} is not in {source}; it has: {names}") from None
        self.message = msg
        self.frame_id: int = msg.frame_id
        self.is_extended: bool = msg.is_extended_frame
        self.length: int = msg.length
        self.is_fd: bool = bool(msg.is_fd) or msg.length > 8
        axes = [_names(signals.x), _names(signals.y), _names(signals.z)]
        if not axes[0] or len({len(a) for a in axes}) != 1:
            raise LayoutError("signals.x, signals.y and signals.z need the same number of names (one per sample)")
        self.slots = len(axes[0])
        self.accel_names = [a[i] for i in range(self.slots) for a in axes]  # x0 y0 z0 x1 ...
        gains, biases = [], []
        for name in self.accel_names:
            sig = self._signal(name, "accel")
            unit = signals.accel_unit or (sig.unit or "").strip().lower()
            if unit not in G_PER_UNIT:
                raise LayoutError(
                    f"signal {name!r} has unit {sig.unit!r}; set signals.accel_unit to one of count, g, mg, m/s2"
                )
            to_counts = G_PER_UNIT[unit] / LSB_G
            gains.append(_snap(float(sig.scale) * to_counts))
            biases.append(_snap(float(sig.offset) * to_counts))
        self._gain = np.array(gains, dtype=np.float64)
        self._bias = np.array(biases, dtype=np.float64)
        tsig = self._signal(signals.time, "time")
        if tsig.is_float or tsig.is_signed:
            raise LayoutError(f"time signal {signals.time!r} must be an unsigned integer counter")
        self.time_tick_ns = self._tick_ns(tsig, signals.time_tick_us, "time")
        self.time_wrap = 1 << int(tsig.length)
        self.period_tick_ns = 0
        if signals.period is not None:
            psig = self._signal(signals.period, "period")
            self.period_tick_ns = self._tick_ns(psig, signals.period_tick_us, "period")
        if signals.count is not None:
            self._signal(signals.count, "count")

    @classmethod
    def load(cls, dbc: str | None, signals: CanSignals | None, *, fd: bool) -> CanTireLayout:
        """The layout of a rig's ``dbc`` (None: packaged) and ``signals`` (None: packaged defaults)."""
        path = packaged_dbc() if dbc is None else Path(dbc)
        if dbc is not None and signals is None:
            raise LayoutError(f"dbc {dbc!r}: a user DBC needs 'signals' (message, x, y, z, time)")
        try:
            db = cantools.database.load_file(str(path), database_format="dbc", strict=True)
        except FileNotFoundError:
            raise LayoutError(f"dbc {str(path)!r}: no such file") from None
        except Exception as exc:  # cantools raises its own parse errors
            raise LayoutError(f"dbc {str(path)!r}: cannot be parsed ({exc})") from exc
        return cls(db, signals or (DEFAULT_FD if fd else DEFAULT_CLASSIC), str(path))

    def _signal(self, name: str, role: str) -> Any:
        try:
            return self.message.get_signal_by_name(name)
        except KeyError:
            have = ", ".join(s.name for s in self.message.signals)
            raise LayoutError(f"{role} signal {name!r} is not in message {self.message.name}; it has: {have}") from None

    @staticmethod
    def _tick_ns(sig: Any, override_us: int | None, role: str) -> int:
        if override_us is not None:
            tick = override_us * 1000
        else:
            unit = (sig.unit or "").strip()
            if unit not in NS_PER_UNIT:
                raise LayoutError(
                    f"{role} signal {sig.name!r} has unit {sig.unit!r}; use us, ms or s in the DBC "
                    f"or set signals.{role}_tick_us"
                )
            tick = round(float(sig.scale) * NS_PER_UNIT[unit])
        if tick < 1000 or tick % 1000:
            raise LayoutError(f"{role} signal {sig.name!r}: tick {tick} ns; sovkit needs a whole number of µs")
        return int(tick)

    def matches(self, msg: can.Message) -> bool:
        """True if ``msg`` has this layout's identifier."""
        return bool(msg.arbitration_id == self.frame_id and msg.is_extended_id == self.is_extended)

    def decode(self, data: bytes | bytearray) -> DecodedFrame:
        """Samples of one frame's data (cantools does the bits); raises ValueError if bad."""
        values = self.message.decode(bytes(data), decode_choices=False, scaling=False, allow_truncated=False)
        try:
            raw = np.array([values[k] for k in self.accel_names], dtype=np.float64)
            time_raw = int(values[self.signals.time])
            period_raw = None if self.signals.period is None else int(values[self.signals.period])
            n = self.slots if self.signals.count is None else int(values[self.signals.count])
        except KeyError as exc:  # a multiplexed message without our signals
            raise ValueError(f"signal {exc.args[0]!r} missing in this frame") from exc
        if not 0 <= n <= self.slots:
            raise ValueError(f"sample count {n} outside 0..{self.slots}")
        counts = (raw * self._gain + self._bias).reshape(self.slots, 3)[:n]
        return DecodedFrame(time_raw, period_raw, counts)

    def encode(self, time_raw: int, period_raw: int | None, counts: npt.NDArray[Any]) -> bytes:
        """One frame's data for ``counts`` [n, 3] (fakes and tests; inverse of :meth:`decode`)."""
        n = len(counts)
        if not 1 <= n <= self.slots:
            raise ValueError(f"a frame holds 1..{self.slots} samples, not {n}")
        flat = np.zeros(self.slots * 3)
        flat[: n * 3] = np.asarray(counts, dtype=np.float64).reshape(-1)
        raw = np.rint((flat - self._bias) / self._gain)
        values: dict[str, int] = dict(zip(self.accel_names, raw.astype(int).tolist(), strict=True))
        values[self.signals.time] = time_raw % self.time_wrap
        if self.signals.period is not None:
            values[self.signals.period] = period_raw or 0
        if self.signals.count is not None:
            values[self.signals.count] = n
        for sig in self.message.signals:  # signals we do not use (status bits, counters)
            values.setdefault(sig.name, 0)
        return bytes(self.message.encode(values, scaling=False, padding=True, strict=True))


def _snap(x: float) -> float:
    """Round factors like 0.049 / 0.049 = 0.9999999999999999 to the integer they mean."""
    r = round(x)
    return float(r) if abs(x - r) < 1e-9 * max(1.0, abs(x)) else x


class PeriodEstimate:
    """The sample period in device time, from the frames' own timestamps.

    A device reports its period in whole µs (312 at 3200 Hz, truly 312.5); counting a long
    gap with that would be off by a sample every 0.1 s. The mean spacing over all
    contiguous frames telescopes to (last - first) / samples, exact to 1 tick / samples.
    """

    MIN_SAMPLES = 64

    def __init__(self, tick_ns: int, wrap: int) -> None:
        self.tick_ns = tick_ns
        self.wrap = wrap
        self._sum_ticks = 0
        self._samples = 0
        self._prev: tuple[int, int] | None = None  # (time_raw, n)

    def update(self, time_raw: int, n: int, nominal_ns: float) -> float:
        """Account one frame; return the best period (ns) for it."""
        est = self.value(nominal_ns)
        if self._prev is not None:
            prev_raw, prev_n = self._prev
            dt = (time_raw - prev_raw) % self.wrap
            if prev_n and abs(dt * self.tick_ns - prev_n * est) < est / 2:
                self._sum_ticks += dt
                self._samples += prev_n
                est = self.value(nominal_ns)
        self._prev = (time_raw, n)
        return est

    def value(self, nominal_ns: float) -> float:
        """The estimate, or ``nominal_ns`` until enough contiguous samples were seen."""
        if self._samples < self.MIN_SAMPLES:
            return nominal_ns
        return self._sum_ticks * self.tick_ns / self._samples


class TireCanProtocol:
    """CAN messages in, records out: every frame raw, samples through the tire stream."""

    def __init__(
        self,
        layout: CanTireLayout,
        *,
        wheel: str,
        calibration: TireCalibration | None = None,
        rate: float = 500.0,
        hold_ns: int = 2_000_000_000,
        fd: bool = False,
        link_latency_ns: int = 0,
    ) -> None:
        self.layout = layout
        self.rate = rate
        self.nominal_period_ns = 1e9 / rate
        self.raw_topic = f"/tire/{wheel}/raw"
        self.raw_codec = frame_codec(f"tire_{wheel}", fd=fd)
        self.stream = TireSampleStream(
            wheel,
            calibration or TireCalibration(),
            ClockModel(tick_ns=layout.time_tick_ns, wrap_ticks=layout.time_wrap, confirm_resets=True),
            hold_ns=hold_ns,
            nominal_period_us=round(1e6 / rate),
            link_latency_ns=link_latency_ns,
        )
        self.period = PeriodEstimate(layout.time_tick_ns, layout.time_wrap)
        self._tick_us = layout.time_tick_ns // 1000
        self.frames = 0  # every frame seen (raw records)
        self.decoded = 0  # frames of our layout decoded into samples
        self.unknown_id = 0
        self.bad_dlc = 0
        self.decode_errors = 0
        self.remote_frames = 0
        self.error_frames = 0
        self.bus_off = 0
        self.truncated_raw = 0  # FD frames on a classic raw topic (first 8 bytes kept)

    def describe(self) -> list[TopicSpec]:
        """Accel and raw topics."""
        return [self.stream.describe(), TopicSpec(self.raw_topic, self.raw_codec.schema)]

    def feed(self, msg: can.Message, host_ns: int) -> list[Record]:
        """One received frame at host time ``host_ns``."""
        data = bytes(msg.data)
        out = [
            Record(
                self.raw_topic,
                host_ns,
                host_ns,
                self.raw_codec.encode(
                    host_ns,
                    msg.arbitration_id,
                    data,
                    dlc=msg.dlc,
                    is_rtr=msg.is_remote_frame,
                    is_extended=msg.is_extended_id,
                    is_error=msg.is_error_frame,
                    is_fd=msg.is_fd,
                    brs=msg.bitrate_switch,
                    esi=msg.error_state_indicator,
                ),
                self.frames & 0xFFFFFFFF,
            )
        ]
        self.frames += 1
        if len(data) > 8 and self.raw_codec.schema == "can_msgs/msg/Frame":
            self.truncated_raw += 1
        if msg.is_error_frame:
            self.error_frames += 1
            if msg.arbitration_id & CAN_ERR_BUSOFF:
                self.bus_off += 1
        elif not self.layout.matches(msg):
            self.unknown_id += 1
        elif msg.is_remote_frame:
            self.remote_frames += 1
        elif len(data) != self.layout.length:
            self.bad_dlc += 1
        else:
            out.extend(self._samples(data, host_ns))
        return out

    def feed_many(self, batch: Iterable[tuple[can.Message, int]]) -> list[Record]:
        """Several (message, host ns) pairs in arrival order."""
        out: list[Record] = []
        last = None
        for msg, host_ns in batch:
            out.extend(self.feed(msg, host_ns))
            last = host_ns
        if last is not None:
            out.extend(self.stream.release(last))
        return out

    def _samples(self, data: bytes, host_ns: int) -> list[Record]:
        try:
            frame = self.layout.decode(data)
        except (ValueError, cantools.database.DecodeError) as exc:
            self.decode_errors += 1
            if self.decode_errors <= 3:
                log.warning("tire frame 0x%X rejected: %s", self.layout.frame_id, exc)
            return []
        n = len(frame.counts)
        if n == 0:
            return []
        nominal = self.nominal_period_ns
        if frame.period_raw:
            nominal = frame.period_raw * self.layout.period_tick_ns
        period_ns = self.period.update(frame.time_raw, n, nominal)
        self.decoded += 1
        return self.stream.add(frame.time_raw * self._tick_us, 0, frame.counts, host_ns, period_ns=period_ns)

    def release(self, host_ns: int) -> list[Record]:
        """Samples whose hold time has passed (call when the bus is idle)."""
        return self.stream.release(host_ns)

    def flush(self, host_ns: int) -> list[Record]:
        """Everything still held (end of recording)."""
        return self.stream.release(host_ns, everything=True)

    def stats(self) -> dict[str, float | int | str]:
        """Counters for diagnostics."""
        s = self.stream
        return {
            "frames": self.frames,
            "frames_decoded": self.decoded,
            "samples": s.samples,
            "samples_lost": s.samples_lost,
            "gaps": s.gaps,
            "unknown_id": self.unknown_id,
            "bad_dlc": self.bad_dlc,
            "decode_errors": self.decode_errors,
            "rejected": self.bad_dlc + self.decode_errors + self.remote_frames + s.late_frames,
            "late_frames": s.late_frames,
            "repaired_frames": s.repaired_frames,
            "remote_frames": self.remote_frames,
            "error_frames": self.error_frames,
            "bus_off": self.bus_off,
            "truncated_raw": self.truncated_raw,
            "resets": s.resets,
            **s.clock.counters(),
            "period_us": round(self.period.value(self.nominal_period_ns) / 1000, 4),
        }
