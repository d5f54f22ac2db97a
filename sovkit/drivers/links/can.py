"""A python-can bus opened from the rig config, read with honest receive times, reopened when lost.

Any python-can interface works (socketcan, slcan, pcan, kvaser, vector, virtual,
udp_multicast, ...); config files and environment variables of python-can are ignored,
so the rig file alone decides. A receive error (adapter unplugged, interface down) closes
the bus and reopens it with backoff; a bus-off error frame reopens it at once, which
re-initialises the controller on adapters such as slcan, pcan and kvaser.

Receive time: for buses with a file descriptor the link waits in ``select`` and stamps
the first frame of each wake-up with the wake-up time, before python-can parses it (slcan
reads byte by byte, ~0.4 ms for a 64-byte FD line). Later frames of the same wake-up get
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
from sovkit.drivers.tire.can_protocol import CAN_ERR_BUSOFF
from sovkit.errors import DeviceError
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)
Batch = list[tuple[can.Message, int]]
BUS_TIME_WINDOW_NS = 1_000_000_000  # a Message.timestamp this far behind "now" is not realtime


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
    ) -> None:
        super().__init__(name, backoff)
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

    @property
    def where(self) -> str:
        """``interface:channel`` for messages."""
        return f"{self.interface}:{self.channel}"

    def open(self) -> None:
        """Open the bus or raise DeviceError naming it."""
        kwargs: dict[str, Any] = {"fd": self.fd, **self.options}
        if self.bitrate is not None:
            kwargs["bitrate"] = self.bitrate
        if self.filters:
            kwargs["can_filters"] = self.filters
        try:
            bus = can.Bus(channel=self.channel, interface=self.interface, ignore_config=True, **kwargs)
        except (can.CanError, OSError, ValueError, TypeError, ImportError) as exc:
            raise DeviceError(f"{self.name}: cannot open CAN bus {self.where}: {exc}") from exc
        self.bus = bus
        try:  # virtual and some vendor buses have no file descriptor: then recv(timeout) waits
            fd = bus.fileno()
            self._fd = fd if isinstance(fd, int) and fd >= 0 else None
        except (NotImplementedError, can.CanError, OSError, ValueError):
            self._fd = None

    def close(self) -> None:
        """Shut the bus down if open."""
        bus, self.bus, self._fd = self.bus, None, None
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
                    self.close()
                    consecutive_errors = 0
                continue
            consecutive_errors = 0
            if batch:
                self.frames += len(batch)
                on_batch(batch)
                if any(m.is_error_frame and m.arbitration_id & CAN_ERR_BUSOFF for m, _ in batch):
                    self.recoveries += 1
                    self._event(f"bus-off on {self.where}; reopening the bus")
                    self.close()
            elif on_idle is not None:
                on_idle(now_ns())

    def _read_batch(self) -> Batch:
        bus = self.bus
        assert bus is not None
        first_at: int | None = None
        if self._fd is not None:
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
