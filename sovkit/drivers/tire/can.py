"""ADXL375 tire MCU over CAN: rig config, and the driver that joins bus, protocol and recorder.

The wire format is described by a DBC (``sovkit/schemas/tire.dbc`` by default, see
docs/protocols/tire-can.md); the DBC file goes into the log as an attachment so the raw
frames on ``/tire/<wheel>/raw`` can always be decoded again.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import can

from sovkit.drivers.base import ThreadedDriver
from sovkit.drivers.links.can import CanLink, gs_usb_channel
from sovkit.drivers.tire.adxl375 import TireCalibration
from sovkit.drivers.tire.can_protocol import CanSignals, CanTireLayout, LayoutError, TireCanProtocol
from sovkit.record import TopicSpec
from sovkit.timebase import now_ns

DBC_MEDIA_TYPE = "application/x-dbc"
OptionValue = int | float | str | bool


@dataclass(frozen=True)
class CanFilter:
    """A python-can receive filter: a frame passes if ``id & can_mask == can_id & can_mask``."""

    can_id: int
    can_mask: int = 0x7FF
    extended: bool = False


@dataclass(frozen=True)
class TireCanConfig:
    """``kind: tire-can`` in a rig file."""

    kind: Literal["tire-can"]
    interface: str  # any python-can interface: socketcan, slcan, pcan, kvaser, vector, virtual, ...
    channel: str
    wheel: str
    bitrate: int = 500_000
    fd: bool = False  # open the bus in CAN FD mode (and expect the FD layout by default)
    dbc: str | None = None  # None = the packaged sovkit/schemas/tire.dbc
    signals: CanSignals | None = None  # message/signal names of a user DBC
    filters: list[CanFilter] = field(default_factory=list)  # empty: receive everything
    options: dict[str, OptionValue] = field(default_factory=dict)  # more python-can Bus arguments
    rate: float = 500.0  # nominal sample rate; the period when frames do not carry one
    timestamps: Literal["auto", "host"] = "auto"  # auto: use python-can's stamp when earlier
    link_latency_us: float = 0.0  # known fixed delay from sample to host receive, subtracted
    calibration: TireCalibration = field(default_factory=TireCalibration)
    hold_seconds: float = 2.0  # delay before stamping: at 1 s the clock model has not settled (issue 18)

    def __post_init__(self) -> None:
        if not self.wheel.isidentifier():
            raise ValueError(f"wheel {self.wheel!r}: use a short name such as fr, fl, rr, rl")
        if self.interface not in can.VALID_INTERFACES:
            raise ValueError(
                f"interface {self.interface!r}: not a python-can interface; allowed: "
                + ", ".join(sorted(can.VALID_INTERFACES))
            )
        if self.interface == "gs_usb":
            if self.fd:
                raise ValueError("fd: true: python-can's gs_usb interface has no CAN FD; use fd: false")
            gs_usb_channel(self.channel)  # raises ValueError naming the accepted forms
        if not 1 <= self.rate <= 10000:
            raise ValueError(f"rate {self.rate}: expected 1..10000 Hz")
        if self.bitrate <= 0:
            raise ValueError(f"bitrate {self.bitrate}: expected a positive bit/s value such as 500000")
        try:
            layout = CanTireLayout.load(self.dbc, self.signals, fd=self.fd)
        except LayoutError as exc:
            raise ValueError(str(exc)) from exc
        if layout.is_fd and not self.fd:
            raise ValueError(f"message {layout.message.name} is a CAN FD frame ({layout.length} bytes); set fd: true")

    def layout(self) -> CanTireLayout:
        """The DBC layout this config names."""
        return CanTireLayout.load(self.dbc, self.signals, fd=self.fd)


class TireCanDriver(ThreadedDriver):
    """Reads a tire MCU from a python-can bus and feeds :class:`TireCanProtocol`."""

    def __init__(self, name: str, config: TireCanConfig) -> None:
        super().__init__(name)
        self.config = config
        layout = config.layout()
        self.dbc_path = Path(layout.source)
        self.protocol = TireCanProtocol(
            layout,
            wheel=config.wheel,
            calibration=config.calibration,
            rate=config.rate,
            hold_ns=int(config.hold_seconds * 1e9),
            fd=config.fd,
            link_latency_ns=round(config.link_latency_us * 1000),
        )
        self.link = CanLink(
            interface=config.interface,
            channel=config.channel,
            name=name,
            bitrate=config.bitrate,
            fd=config.fd,
            filters=[{"can_id": f.can_id, "can_mask": f.can_mask, "extended": f.extended} for f in config.filters],
            options=config.options,
            timestamps=config.timestamps,
        )
        self._lock = threading.Lock()

    def describe(self) -> list[TopicSpec]:
        """See :meth:`TireCanProtocol.describe`."""
        return self.protocol.describe()

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """The DBC, so the raw frames of the log can be decoded again: (name, media type, data)."""
        return [(f"{self.name}/{self.dbc_path.name}", DBC_MEDIA_TYPE, self.dbc_path.read_bytes())]

    def open(self) -> None:
        """Open the bus (DeviceError if it is not there)."""
        self.link.open()

    def run(self, stop: threading.Event) -> None:
        """Read, decode, emit; reopen after errors; flush at the end."""
        self.link.run(self._on_batch, stop, self._on_idle)
        with self._lock:
            records = self.protocol.flush(now_ns())
        self.emit(records)
        self.link.close()

    def _on_batch(self, batch: list[tuple[can.Message, int]]) -> None:
        with self._lock:
            records = self.protocol.feed_many(batch)
        self.emit(records)

    def _on_idle(self, host_ns: int) -> None:
        with self._lock:
            records = self.protocol.release(host_ns)
        self.emit(records)

    def stats(self) -> dict[str, float | int | str]:
        """Protocol counters plus link counters."""
        with self._lock:
            out = self.protocol.stats()
        link = self.link
        extra = {"recoveries": link.recoveries, "recv_errors": link.recv_errors}
        if link.interface == "slcan":
            extra["rejected_lines"] = link.rejected_lines
        out.update(link.link_stats(**extra))
        out.update(self.supervision_stats())
        return out
