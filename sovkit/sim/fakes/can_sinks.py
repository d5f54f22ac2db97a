"""Where the fake CAN tire's frames go: any python-can bus, or a fake slcan adapter on a pty.

:class:`BusSink` sends on a python-can bus (``virtual`` in-process, ``udp_multicast`` or
socketcan/vcan across processes). :class:`SlcanAdapter` is a Lawicel ASCII USB-CAN adapter
on a pseudo-terminal, read by python-can's own ``slcan`` interface through a real serial
boundary.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import struct
import termios
import time
from pathlib import Path
from typing import Any, Protocol

import can

from sovkit.sim.fakes.pty import PtyLink


class CanSink(Protocol):
    """Where the fake's frames go."""

    def open(self) -> None:
        """Start (plug in, open the bus)."""

    def ready(self) -> bool:
        """True when a sent frame reaches a reader."""

    def send(self, msg: can.Message) -> bool:
        """Send one frame; True if it went out."""

    def poll(self) -> None:
        """Serve the host side (commands) between frames."""

    def unplug(self) -> None:
        """Pull the cable (where that means something)."""

    def plug(self) -> None:
        """Plug it back."""

    def close(self) -> None:
        """Stop."""


class BusSink:
    """Any python-can bus (the fake's side of it)."""

    def __init__(self, interface: str, channel: str, *, fd: bool = False, **options: Any) -> None:
        if interface == "udp_multicast":
            options.setdefault("hop_limit", 0)  # loopback only: never onto a network
            fd = True  # the sender may always send FD; receivers with fd=False drop FD frames
        self.interface, self.channel, self.fd, self.options = interface, channel, fd, options
        self.bus: can.BusABC | None = None
        self.send_errors = 0

    def open(self) -> None:
        """Open the bus."""
        self.bus = can.Bus(
            channel=self.channel, interface=self.interface, fd=self.fd, ignore_config=True, **self.options
        )

    def ready(self) -> bool:
        """A bus has no notion of a listener: always."""
        return self.bus is not None

    def send(self, msg: can.Message) -> bool:
        """Send; False if the bus refused."""
        if self.bus is None:
            return False
        try:
            self.bus.send(msg, timeout=0.1)
        except can.CanError:
            self.send_errors += 1
            return False
        return True

    def poll(self) -> None:
        """Nothing to serve."""

    def unplug(self) -> None:
        """Buses are not unplugged by the fake."""

    def plug(self) -> None:
        """See :meth:`unplug`."""

    def close(self) -> None:
        """Shut the bus down."""
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None


def lawicel_line(msg: can.Message) -> bytes:
    """The Lawicel/slcan ASCII line of a received frame (t, T, d, D, b, B, r, R)."""
    dlc = can.util.len2dlc(msg.dlc) if msg.is_fd else msg.dlc
    ident = f"{msg.arbitration_id:08X}" if msg.is_extended_id else f"{msg.arbitration_id:03X}"
    if msg.is_remote_frame:
        kind = "R" if msg.is_extended_id else "r"
        return f"{kind}{ident}{dlc:X}\r".encode()
    if msg.is_fd:
        kind = ("B" if msg.bitrate_switch else "D") if msg.is_extended_id else ("b" if msg.bitrate_switch else "d")
    else:
        kind = "T" if msg.is_extended_id else "t"
    return f"{kind}{ident}{dlc:X}{bytes(msg.data).hex().upper()}\r".encode()


class SlcanAdapter:
    """A fake slcan (Lawicel) USB-CAN adapter on a pty symlinked at ``link``.

    It answers the host's commands (``S``/``s`` bitrate, ``Y`` data bitrate, ``O``/``L``
    open, ``C`` close, ``V``, ``N``, ``F``, transmit ``t``/``T``/``d``/...) with ``\\r`` or
    BEL, and relays bus frames to the host only while the channel is open.

    Like the firmware of a real adapter it queues received frames in a FIFO of
    ``fifo_bytes`` and sends whole lines from it as the host reads; when the host falls
    behind and the FIFO is full, a new frame is dropped whole (``send`` returns False).
    It never sends part of a line: bytes cut off mid-line would splice two frames into one
    that parses (the slcan ASCII line has no checksum).
    """

    VERSION = b"V1013\r"
    SERIAL = b"NSOV1\r"

    def __init__(self, link: str | Path, *, fifo_bytes: int = 8192) -> None:
        self.pty = PtyLink(link)
        self.fifo_bytes = fifo_bytes  # ~55 FD frames of 64 bytes, ~370 classic frames
        self._out = bytearray()  # accepted lines not yet written to the pty
        self.frames_overflowed = 0  # dropped whole: the FIFO was full
        self.bytes_lost = 0  # still in the FIFO when the cable was pulled
        self.is_open = False
        self.bitrate_cmd = ""
        self.commands: list[str] = []
        self.transmitted: list[str] = []  # frames the host sent
        self._buf = b""

    def open(self) -> None:
        """Plug in."""
        self.pty.plug()

    def ready(self) -> bool:
        """The host has the port open and the CAN channel opened."""
        return self.is_open and self.pty.reader_present

    def poll(self) -> None:
        """Send what the FIFO holds, as far as the host reads; read and answer what the host sent."""
        self._push()
        data = self.pty.read_available()
        if not data:
            if not self.pty.reader_present:
                self.is_open = False  # port closed: the adapter resets its channel
                self._out.clear()
            return
        self._buf += data
        *lines, self._buf = self._buf.split(b"\r")
        for raw in lines:
            self._out += self._answer(raw.decode("ascii", "replace").strip("\n"))  # in order, after queued frames
        self._push()

    def _answer(self, cmd: str) -> bytes:
        ok, err = b"\r", b"\a"
        self.commands.append(cmd)
        if not cmd:
            return ok
        op = cmd[0]
        if op in "Ss" and not self.is_open:
            self.bitrate_cmd = cmd
            return ok
        if op == "Y" and not self.is_open:
            return ok
        if op in "OL":
            if self.is_open:
                return err  # already open, as a real adapter answers
            self.is_open = True
            return ok
        if op == "C":
            self.is_open = False
            return ok
        if op == "V":
            return self.VERSION
        if op == "N":
            return self.SERIAL
        if op == "F":
            return b"F00\r"
        if op in "tTrRdDbB":
            if not self.is_open:
                return err
            self.transmitted.append(cmd)
            return b"z\r" if op in "tdb" else b"Z\r"
        return err

    def send(self, msg: can.Message) -> bool:
        """Relay one bus frame to the host; False while the channel is closed (see :meth:`poll`)."""
        if not self.is_open:
            return False
        self._push()
        line = lawicel_line(msg)
        if len(self._out) + len(line) > self.fifo_bytes:
            self.frames_overflowed += 1
            return False
        self._out += line
        self._push()
        return True

    @property
    def queued_bytes(self) -> int:
        """Bytes in the FIFO, not yet written to the pty."""
        return len(self._out)

    def _push(self) -> None:
        """Write from the FIFO what the pty takes now."""
        while self._out:
            n = self.pty.write_some(bytes(self._out))
            if n <= 0:
                return
            del self._out[:n]

    def unplug(self) -> None:
        """Pull the USB cable, once the host has read what was already sent (closing a pty drops it)."""
        self.drain()
        self.bytes_lost += len(self._out)
        self._out.clear()
        self.is_open = False
        self._buf = b""
        self.pty.unplug()

    def drain(self, timeout: float = 2.0) -> int:
        """Wait until the host's side of the pty has no unread bytes; returns what is left (0: all read)."""
        deadline = time.monotonic() + timeout
        left = 0
        while self.pty.master is not None and self.pty.reader_present:
            self._push()
            time.sleep(0.005)  # the tty layer moves written bytes to the reader's queue asynchronously
            left = self.unread() + len(self._out)
            if left == 0 or time.monotonic() > deadline:
                break
        return left

    def unread(self) -> int:
        """Bytes written to the host that it has not read yet (FIONREAD on the slave)."""
        try:
            fd = os.open(self.pty.slave_name, os.O_RDONLY | os.O_NOCTTY | os.O_NONBLOCK)
        except OSError:
            return 0
        try:
            return int(struct.unpack("i", fcntl.ioctl(fd, termios.FIONREAD, b"\0\0\0\0"))[0])
        finally:
            with contextlib.suppress(OSError):
                os.close(fd)

    def plug(self) -> None:
        """Plug it back (a new pty behind the same path)."""
        self.pty.plug()

    def close(self) -> None:
        """Unplug for good."""
        self.unplug()
