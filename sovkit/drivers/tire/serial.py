"""ADXL375 tire MCU over serial: sans-I/O protocol plus a thin pyserial transport."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Literal

from sovkit.clock import ClockModel
from sovkit.drivers.base import ThreadedDriver
from sovkit.drivers.links.serial import SerialLink
from sovkit.drivers.tire.adxl375 import TireCalibration
from sovkit.drivers.tire.frame import AsciiParser, FrameV1Parser
from sovkit.drivers.tire.stream import TireSampleStream
from sovkit.record import Record, TopicSpec
from sovkit.schemas.raw import SCHEMA as RAW_SCHEMA
from sovkit.schemas.raw import RawChunkCodec
from sovkit.timebase import now_ns


@dataclass(frozen=True)
class TireSerialConfig:
    """``kind: tire-serial`` in a rig file."""

    kind: Literal["tire-serial"]
    port: str
    wheel: str
    baud: int = 921600
    format: Literal["frame-v1", "ascii"] = "frame-v1"
    rate: float = 500.0  # nominal sample rate; used when the format carries no period
    calibration: TireCalibration = field(default_factory=TireCalibration)
    hold_seconds: float = 2.0  # delay before stamping: at 1 s the clock model has not settled (issue 18)
    link_latency_us: float = 0.0  # known fixed delay from measurement to host read, subtracted

    def __post_init__(self) -> None:
        if not self.wheel.isidentifier():
            raise ValueError(f"wheel {self.wheel!r}: use a short name such as fr, fl, rr, rl")
        if not 1 <= self.rate <= 10000:
            raise ValueError(f"rate {self.rate}: expected 1..10000 Hz")


class TireSerialProtocol:
    """Bytes in, records out: raw chunk, decoded frames, counters; no port involved."""

    def __init__(self, config: TireSerialConfig) -> None:
        self.config = config
        self.parser: FrameV1Parser | AsciiParser = FrameV1Parser() if config.format == "frame-v1" else AsciiParser()
        self.raw_topic = f"/tire/{config.wheel}/raw"
        self.raw_codec = RawChunkCodec(f"tire_{config.wheel}")
        self.stream = TireSampleStream(
            config.wheel,
            config.calibration,
            ClockModel(tick_ns=1000, wrap_ticks=1 << 32, confirm_resets=True),
            hold_ns=int(config.hold_seconds * 1e9),
            nominal_period_us=round(1e6 / config.rate),
            link_latency_ns=round(config.link_latency_us * 1000),
        )
        self.chunks = 0
        self._last_seq: int | None = None
        self.frames_lost = 0

    def describe(self) -> list[TopicSpec]:
        """Accel and raw topics."""
        return [self.stream.describe(), TopicSpec(self.raw_topic, RAW_SCHEMA)]

    def feed(self, data: bytes, host_ns: int) -> list[Record]:
        """Push one chunk as read from the link at ``host_ns``."""
        out = [Record(self.raw_topic, host_ns, host_ns, self.raw_codec.encode(host_ns, data), self.chunks)]
        self.chunks += 1
        for frame in self.parser.feed(data):
            if frame.seq is not None:
                if self._last_seq is not None:
                    skipped = (frame.seq - self._last_seq - 1) & 0xFFFF
                    if 0 < skipped < 0x8000:
                        self.frames_lost += skipped
                self._last_seq = frame.seq
            out.extend(self.stream.add(frame.t_us, frame.period_us, frame.counts, host_ns))
        if not out[1:]:
            out.extend(self.stream.release(host_ns))
        return out

    def flush(self, host_ns: int) -> list[Record]:
        """Everything still held (end of recording)."""
        return self.stream.release(host_ns, everything=True)

    def stats(self) -> dict[str, float | int | str]:
        """Counters for diagnostics."""
        p, s = self.parser, self.stream
        return {
            "frames": p.frames,
            "samples": s.samples,
            "samples_lost": s.samples_lost,
            "frames_lost": self.frames_lost,
            "gaps": s.gaps,
            "crc_errors": p.crc_errors,
            "rejected": getattr(p, "bad_headers", 0) + getattr(p, "bad_lines", 0) + s.late_frames,
            "late_frames": s.late_frames,
            "repaired_frames": s.repaired_frames,
            "garbage_bytes": p.garbage_bytes,
            "resets": s.resets,
            **s.clock.counters(),
        }


class TireSerialDriver(ThreadedDriver):
    """Reads a tire MCU through ``serial_for_url`` and feeds :class:`TireSerialProtocol`."""

    def __init__(self, name: str, config: TireSerialConfig) -> None:
        super().__init__(name)
        self.config = config
        self.protocol = TireSerialProtocol(config)
        self.link = SerialLink(config.port, config.baud, name=name)
        self._lock = threading.Lock()  # protocol state: the reader thread and stats() share it

    def describe(self) -> list[TopicSpec]:
        """See :meth:`TireSerialProtocol.describe`."""
        return self.protocol.describe()

    def open(self) -> None:
        """Open the port (DeviceError if it is missing)."""
        self.link.open()

    def run(self, stop: threading.Event) -> None:
        """Read, decode, emit; reconnect on unplug; flush at the end."""
        self.link.run(self._on_data, stop)
        with self._lock:
            records = self.protocol.flush(now_ns())
        self.emit(records)
        self.link.close()

    def _on_data(self, data: bytes, host_ns: int) -> None:
        with self._lock:
            records = self.protocol.feed(data, host_ns)
        self.emit(records)

    def stats(self) -> dict[str, float | int | str]:
        """Protocol counters plus link counters."""
        with self._lock:
            out = self.protocol.stats()
        out.update(self.link.link_stats(bytes=self.link.bytes_read))
        out.update(self.supervision_stats())
        return out
