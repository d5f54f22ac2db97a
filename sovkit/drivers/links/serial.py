"""A serial port that reads what is waiting, stamps it, and reconnects after an unplug."""

from __future__ import annotations

import contextlib
import logging
import os
import select
import threading
from collections.abc import Callable
from typing import Any

import serial

try:
    import termios

    OPEN_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, OSError, ValueError, termios.error)
except ImportError:  # not POSIX
    OPEN_ERRORS = (serial.SerialException, OSError, ValueError)
try:
    from serial.serialposix import Serial as _PosixSerial
except ImportError:  # not POSIX
    _PosixSerial = None
from sovkit.drivers.links.health import LinkHealth
from sovkit.errors import DeviceError
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)

READ_MAX = 1 << 16  # bytes taken from a tty in one read: more than a 921600 baud link brings in 0.5 s


class SerialLink(LinkHealth):
    """Transport for serial devices, opened with ``serial.serial_for_url``.

    ``loop://``, ``spy://``, ``socket://`` and plain device paths all work. Reads never wait
    for a fixed count: one blocking byte (up to ``read_timeout``) then whatever is
    waiting, so the host receive time is taken as soon as data is there. A POSIX tty
    (a device or a pty) is read the same way with one ``select`` and one ``read`` of what
    is waiting on its descriptor (pyserial's ``read(1)``, ``in_waiting`` and
    ``read(n)`` are five system calls and ~40 µs of Python a wake). A port that
    fails within ``healthy_s`` of opening is reopened with backoff (see :mod:`.health`).
    """

    def __init__(
        self,
        url: str,
        baud: int,
        *,
        name: str,
        read_timeout: float = 0.05,
        backoff: tuple[float, float] = (0.05, 2.0),
        healthy_s: float = 1.0,
    ) -> None:
        super().__init__(name, backoff, healthy_s)
        self.url = url
        self.baud = baud
        self.read_timeout = read_timeout
        self.port: Any = None
        self.bytes_read = 0

    def open(self) -> None:
        """Open the port or raise DeviceError naming it."""
        try:
            self.port = serial.serial_for_url(self.url, baudrate=self.baud, timeout=self.read_timeout)
        except OPEN_ERRORS as exc:  # termios.error: a tty that hangs up while pyserial sets it up (EIO)
            raise DeviceError(f"{self.name}: cannot open {self.url}: {exc}") from exc
        self._opened()

    def write(self, data: bytes) -> None:
        """Send bytes to the device (commands, corrections); ignored while unplugged."""
        if self.port is not None:
            try:
                self.port.write(data)
            except (serial.SerialException, OSError) as exc:
                log.warning("%s: write failed: %s", self.name, exc)

    def close(self) -> None:
        """Close the port if open."""
        if self.port is not None:
            with contextlib.suppress(serial.SerialException, OSError):
                self.port.close()
            self.port = None

    def run(self, on_data: Callable[[bytes, int], None], stop: threading.Event) -> None:
        """Read until ``stop``; calls ``on_data(chunk, host_receive_ns)`` per read."""
        while not stop.is_set():
            if self.port is None and not self._reopen(stop):
                return
            try:
                data = self._read_waiting()
            except (serial.SerialException, OSError) as exc:
                self.disconnects += 1
                self._event(f"disconnected from {self.url}: {exc}")
                self._lost()
                self.close()
                continue
            if data:
                host = now_ns()
                self._delivered = True
                self.bytes_read += len(data)
                on_data(data, host)

    def _read_waiting(self) -> bytes:
        """What the port has, waiting up to ``read_timeout`` for its first byte (b"" if none came)."""
        fd = self._fd
        if fd is None:
            data: bytes = self.port.read(1)
            if data:
                waiting = self.port.in_waiting
                if waiting:
                    data += self.port.read(waiting)
            return data
        if not select.select([fd], [], [], self.read_timeout)[0]:
            return b""
        try:
            data = os.read(fd, READ_MAX)
        except (BlockingIOError, InterruptedError):  # readiness taken back: nothing yet
            return b""
        if not data:  # pyserial's words for a tty that is readable and has nothing: unplugged
            raise serial.SerialException("device reports readiness to read but returned no data")
        return data

    @property
    def _fd(self) -> int | None:
        """The descriptor of a POSIX tty port, read directly; None for URL handlers (loop://, socket://)."""
        port = self.port
        if _PosixSerial is None or type(port) is not _PosixSerial:
            return None
        return port.fd  # type: ignore[no-any-return]

    def _reopen(self, stop: threading.Event) -> bool:
        return self._reopen_with_backoff(self.open, stop, f"reconnected to {self.url}")
