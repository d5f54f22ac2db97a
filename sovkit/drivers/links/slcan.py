"""python-can's slcan bus, reading the serial port in chunks instead of byte by byte.

python-can's ``slcanBus._read`` (4.3 .. 4.6.1, the newest release) calls ``read(1)`` once
per byte: on this project's 2-core machine that is ~0.27 ms of CPU per classic frame and
~1.5 ms per 64-byte FD frame (``benchmarks/slcan_read.py``), so a 3200 Hz FD tire alone
takes about half a core and a loaded in-car computer falls behind the adapter (stress passes
24 and 25 of issue 18: a rising receive floor, a start-up backlog draining at 140 frames/s).
Upstream made the same change (hardbyte/python-can#2028, merged February 2026, not yet in a
release); this subclass only replaces ``_read`` and keeps everything else of python-can's bus
(commands, parsing, errors).

The line buffer is bounded: a line longer than ``MAX_LINE`` (the longest slcan line, an
extended FD frame with a timestamp, is 143 bytes), or bytes that never end a line, are
dropped up to the next line end, counted (``rejected_lines``, ``rejected_bytes``) and
logged; python-can's own read kept them all and parsed the start of such a line as a frame.
"""

from __future__ import annotations

import logging
import time

from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

log = logging.getLogger(__name__)
MAX_LINE = 256  # bytes, terminator included


class SlcanBus(slcanBus):  # type: ignore[misc]
    """``interface: slcan``: python-can's bus with a chunked read (see the module docstring)."""

    rejected_lines = 0  # lines over MAX_LINE (or without an end) dropped
    rejected_bytes = 0
    _skipping = False  # inside a rejected line: drop up to the next line end

    def _read(self, timeout: float | None) -> str | None:
        """The next line up to and including its terminator, or None after ``timeout`` seconds."""
        deadline = None if timeout is None else time.monotonic() + timeout
        buf: bytearray = self._buffer
        port = self.serialPortOrig
        with error_check("Could not read from serial device"):
            while True:
                line = self._take_line(buf)
                if line is not None:
                    return line
                # what is waiting, or one byte within the port's own short timeout
                chunk = port.read(max(1, port.in_waiting))
                if chunk:
                    buf.extend(chunk)
                    continue
                if deadline is not None and time.monotonic() >= deadline:
                    return None

    @property
    def has_line(self) -> bool:
        """A complete line is buffered already (a ``select`` on the port would not wake for it)."""
        return any(t in self._buffer for t in (b"\r", b"\a"))

    def _take_line(self, buf: bytearray) -> str | None:
        """Cut the first line off ``buf``: \\r ends a frame or an OK, BEL an error answer.

        Lines over ``MAX_LINE`` bytes are dropped (see the module docstring), so ``buf``
        never holds more than ``MAX_LINE`` bytes plus one read.
        """
        while True:
            ends = [i for i in (buf.find(b"\r"), buf.find(b"\a")) if i >= 0]
            end = min(ends) + 1 if ends else 0
            if self._skipping:
                self.rejected_bytes += end or len(buf)
                del buf[: end or len(buf)]
                self._skipping = not end
                if not end:
                    return None
                continue
            if end and end <= MAX_LINE:
                line = buf[:end].decode("ascii", "replace")
                del buf[:end]
                return line
            if not end and len(buf) <= MAX_LINE:
                return None
            self.rejected_lines += 1
            if self.rejected_lines <= 3 or self.rejected_lines % 1000 == 0:
                log.warning(
                    "slcan %s: no line end within %d bytes (%r...); dropped to the next line end (rejected line %d)",
                    self.channel_info, MAX_LINE, bytes(buf[:16]), self.rejected_lines,
                )  # fmt: skip
            self._skipping = True
