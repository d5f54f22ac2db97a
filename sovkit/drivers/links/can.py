"""A python-can bus opened from the rig config, read with honest receive times, reopened when lost.

Any python-can interface works (socketcan, slcan, pcan, kvaser, vector, virtual,
udp_multicast, ...); config files and environment variables of python-can are ignored,
so the rig file alone decides. A receive error (adapter unplugged, interface down) closes
the bus and reopens it with backoff; a bus-off error frame reopens it at once, which
re-initialises the controller on adapters such as slcan, pcan and kvaser, unless the bus
failed within ``healthy_s`` of opening (a controller that goes bus-off again at once):
then the reopen waits, doubling, like a failed open (see :mod:`.health`).

Receive time: for buses with a file descriptor the link waits in ``select`` and stamps
the first frame of each wake-up with the wake-up time, before python-can parses it. ``slcan``
opens :class:`~sovkit.drivers.links.slcan.SlcanBus`, python-can's bus with a chunked read
(python-can's own reads byte by byte: ~1.5 ms of CPU per 64-byte FD line). Later frames of the same wake-up get
the time ``recv`` returned. With ``timestamps: auto`` python-can's own ``Message.timestamp``
(kernel time on socketcan/udp_multicast, send time on virtual) is used when it is earlier,
as long as it is a plausible realtime stamp. Every candidate is taken after the frame
existed, so the earliest one is the best upper bound the clock model's envelope needs.
"""

from __future__ import annotations

import logging
import select
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import can

from sovkit.drivers.links.health import LinkHealth
from sovkit.drivers.links.slcan import SlcanBus
from sovkit.drivers.tire.can_protocol import CAN_ERR_BUSOFF
from sovkit.errors import DeviceError
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)
Batch = list[tuple[can.Message, int]]
BUS_TIME_WINDOW_NS = 1_000_000_000  # a Message.timestamp this far behind "now" is not realtime


GS_USB_HINT = (
    " (is the candleLight/CANable plugged in, with gs_usb firmware and a udev rule for 1d50:606f? "
    "see docs/protocols/tire-can.md)"
)


def bus_kwargs(
    interface: str,
    channel: str,
    bitrate: int | None,
    *,
    fd: bool = False,
    filters: Sequence[Mapping[str, Any]] = (),
    options: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The ``can.Bus`` arguments of a rig's CAN device.

    ``gs_usb`` (candleLight, CANable with gs_usb firmware) selects its adapter by number, not
    by name: ``channel: "0"`` is the first adapter found (``index``), ``channel: "BUS:ADDRESS"``
    the one at that USB bus and address; it has no CAN FD, so ``fd`` is not passed.
    """
    kwargs: dict[str, Any] = {"interface": interface, "channel": channel, "fd": fd, **dict(options or {})}
    if bitrate is not None:
        kwargs["bitrate"] = bitrate
    if filters:
        kwargs["can_filters"] = [dict(f) for f in filters]
    if interface == "gs_usb":
        del kwargs["fd"]
        where = gs_usb_channel(channel)
        if isinstance(where, int):
            kwargs.setdefault("index", where)
        else:
            kwargs.setdefault("bus", where[0])
            kwargs.setdefault("address", where[1])
    return kwargs


def gs_usb_channel(channel: str) -> int | tuple[int, int]:
    """A gs_usb channel: the adapter's index (``"0"``) or its USB ``"BUS:ADDRESS"``."""
    bus, sep, address = channel.partition(":")
    if channel.isdigit():
        return int(channel)
    if sep and bus.isdigit() and address.isdigit():
        return int(bus), int(address)
    raise ValueError(f"gs_usb channel {channel!r}: expected the adapter's index (0) or its USB BUS:ADDRESS (1:7)")


def gs_usb_probe(name: str, kwargs: Mapping[str, Any]) -> None:
    """Raise a one-line DeviceError when no gs_usb adapter answers to ``kwargs``.

    Looked up before ``can.Bus``: python-can's GsUsbBus failing inside its constructor also
    logs a "not properly shut down" warning, and its messages do not say what to check.
    """
    where = f"{name}: gs_usb adapter {kwargs.get('channel')!r}"
    try:
        import usb.core
        from gs_usb.gs_usb import GsUsb
    except ImportError as exc:
        raise DeviceError(f"{where}: needs the gs_usb package ({exc.name}): pip install 'sovkit[can]'") from exc
    try:
        found = GsUsb.scan()
    except usb.core.NoBackendError as exc:
        raise DeviceError(f"{where}: pyusb finds no libusb (install libusb-1.0-0)") from exc
    except usb.core.USBError as exc:
        raise DeviceError(f"{where}: USB error while scanning ({exc}){GS_USB_HINT}") from exc
    if "index" in kwargs and int(kwargs["index"]) >= len(found):
        raise DeviceError(f"{where}: {len(found)} gs_usb adapters found, no adapter {kwargs['index']}{GS_USB_HINT}")
    if "bus" in kwargs and not any(
        (d.gs_usb.bus, d.gs_usb.address) == (kwargs["bus"], kwargs["address"]) for d in found
    ):
        raise DeviceError(f"{where}: no gs_usb adapter at USB {kwargs['bus']}:{kwargs['address']}{GS_USB_HINT}")


class CanLink(LinkHealth):
    """Transport for CAN devices: open, read batches of (message, host ns), reconnect."""

    def __init__(
        self,
        *,
        interface: str,
        channel: str,
        name: str,
        bitrate: int | None = 500_000,
        fd: bool = False,
        filters: Sequence[Mapping[str, Any]] = (),
        options: Mapping[str, Any] | None = None,
        timestamps: str = "auto",
        poll: float = 0.05,
        backoff: tuple[float, float] = (0.05, 2.0),
        max_batch: int = 256,
        healthy_s: float = 1.0,
    ) -> None:
        super().__init__(name, backoff, healthy_s)
        self.interface = interface
        self.channel = channel
        self.bitrate = bitrate
        self.fd = fd
        self.filters = [dict(f) for f in filters]
        self.options = dict(options or {})
        self.use_bus_time = timestamps == "auto"
        self.poll = poll
        self.max_batch = max_batch
        self.bus: can.BusABC | None = None
        self._fd: int | None = None
        self.frames = 0
        self.recoveries = 0  # reopened after a bus-off error frame
        self.recv_errors = 0  # interface failed to parse a frame (garbage on the adapter link)
        self._rejected_lines_before = 0  # slcan lines without an end in time, on buses closed since

    @property
    def where(self) -> str:
        """``interface:channel`` for messages."""
        return f"{self.interface}:{self.channel}"

    def open(self) -> None:
        """Open the bus or raise DeviceError naming it."""
        kwargs = bus_kwargs(
            self.interface, self.channel, self.bitrate, fd=self.fd, filters=self.filters, options=self.options
        )
        if self.interface == "gs_usb":
            gs_usb_probe(self.name, kwargs)
        try:
            if self.interface == "slcan":  # python-can's own bus, with a chunked serial read
                kwargs.pop("interface")
                bus: can.BusABC = SlcanBus(**kwargs)
            else:
                bus = can.Bus(ignore_config=True, **kwargs)
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
            hint = GS_USB_HINT if self.interface == "gs_usb" else ""
            raise DeviceError(f"{self.name}: cannot open CAN bus {self.where}: {exc}{hint}") from exc
        self.bus = bus
        self._opened()
        try:  # virtual and some vendor buses have no file descriptor: then recv(timeout) waits
            fd = bus.fileno()
            self._fd = fd if isinstance(fd, int) and fd >= 0 else None
        except (NotImplementedError, can.CanError, OSError, ValueError):
            self._fd = None

    @property
    def rejected_lines(self) -> int:
        """slcan lines dropped for having no line end within ``MAX_LINE`` bytes, over every reopen."""
        bus = self.bus
        return self._rejected_lines_before + (bus.rejected_lines if isinstance(bus, SlcanBus) else 0)

    def close(self) -> None:
        """Shut the bus down if open."""
        bus, self.bus, self._fd = self.bus, None, None
        if isinstance(bus, SlcanBus):
            self._rejected_lines_before += bus.rejected_lines
        if bus is not None:
            try:
                bus.shutdown()
            except Exception as exc:  # a dead adapter may fail any way on shutdown
                log.debug("%s: shutdown of %s failed: %s", self.name, self.where, exc)

    def run(
        self,
        on_batch: Callable[[Batch], None],
        stop: threading.Event,
        on_idle: Callable[[int], None] | None = None,
    ) -> None:
        """Read until ``stop``; ``on_batch`` gets (message, host receive ns) in arrival order."""
        consecutive_errors = 0
        while not stop.is_set():
            if self.bus is None and not self._reopen(stop):
                return
            try:
                batch = self._read_batch()
            except can.CanOperationError as exc:
                self.disconnects += 1
                self._event(f"lost {self.where}: {exc}")
                self._lost()
                self.close()
                continue
            except Exception as exc:  # an interface's parser choked on garbage
                self.recv_errors += 1
                consecutive_errors += 1
                if self.recv_errors <= 3:
                    log.warning("%s: receive error on %s: %s", self.name, self.where, exc)
                if consecutive_errors >= 100:
                    self.disconnects += 1
                    self._event(f"{self.where} keeps failing ({exc}); reopening")
                    self._lost()
                    self.close()
                    consecutive_errors = 0
                continue
            consecutive_errors = 0
            if batch:
                self.frames += len(batch)
                self._delivered = True
                on_batch(batch)
                if any(m.is_error_frame and m.arbitration_id & CAN_ERR_BUSOFF for m, _ in batch):
                    self.recoveries += 1
                    self._event(f"bus-off on {self.where}; reopening the bus")
                    self._lost()
                    self.close()
            elif on_idle is not None:
                on_idle(now_ns())

    def _read_batch(self) -> Batch:
        bus = self.bus
        assert bus is not None
        first_at: int | None = None
        if self._fd is not None:
            if not (isinstance(bus, SlcanBus) and bus.has_line):  # else lines wait in its buffer
                ready, _, _ = select.select([self._fd], [], [], self.poll)
                if not ready:
                    return []
            first_at = now_ns()
            msg = bus.recv(0)
        else:
            msg = bus.recv(self.poll)
        batch: Batch = []
        offset = time.time_ns() - now_ns()  # realtime - host timeline, for Message.timestamp
        while msg is not None:
            returned = now_ns()
            host = returned if first_at is None else first_at
            first_at = None
            if self.use_bus_time and msg.timestamp:
                bus_host = round(msg.timestamp * 1e9) - offset
                if returned - BUS_TIME_WINDOW_NS < bus_host < host:
                    host = bus_host
            batch.append((msg, host))
            if len(batch) >= self.max_batch:
                break
            msg = bus.recv(0)
        return batch

    def _reopen(self, stop: threading.Event) -> bool:
        return self._reopen_with_backoff(self.open, stop, f"reopened {self.where}")
