"""A pseudo-terminal whose slave is symlinked where a rig expects a serial port.

The fake device holds the master. Like a USB-CDC device that waits for the host to
assert DTR, it can tell whether anybody has the port open (the master polls HUP while
no one does).
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import tty
from pathlib import Path


class PtyLink:
    """Create, write to, unplug and re-plug a pty at ``link``."""

    def __init__(self, link: str | Path) -> None:
        self.link = Path(link)
        self.master: int | None = None
        self.slave_name = ""
        self.bytes_dropped = 0
        self._poll = select.poll()

    def plug(self) -> None:
        """Create a new pty and point ``link`` at its slave (atomically)."""
        master, slave = os.openpty()
        tty.setraw(slave)
        self.slave_name = os.ttyname(slave)
        os.close(slave)
        os.set_blocking(master, False)
        self.master = master
        self._poll = select.poll()
        self._poll.register(master, select.POLLHUP)
        tmp = self.link.with_name(self.link.name + ".tmp")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(self.slave_name, tmp)
        os.replace(tmp, self.link)

    def unplug(self) -> None:
        """Close the master (the reader sees a hang-up) and remove the link."""
        if self.master is not None:
            os.close(self.master)
            self.master = None
        with contextlib.suppress(FileNotFoundError):
            if self.link.is_symlink():
                self.link.unlink()

    @property
    def reader_present(self) -> bool:
        """True while some process has the slave open."""
        if self.master is None:
            return False
        return not any(ev & select.POLLHUP for _, ev in self._poll.poll(0))

    def write(self, data: bytes) -> bool:
        """Write everything or drop the rest (full buffer, no reader); True if all went out."""
        if self.master is None:
            self.bytes_dropped += len(data)
            return False
        view = memoryview(data)
        while view:
            n = self.write_some(view)
            if n <= 0:
                self.bytes_dropped += len(view)
                return False
            view = view[n:]
        return True

    def write_some(self, data: bytes | memoryview) -> int:
        """Write what the pty takes now without blocking; the number of bytes written (0: full, no reader)."""
        if self.master is None or not data:
            return 0
        try:
            return os.write(self.master, data)
        except BlockingIOError:
            return 0
        except OSError as exc:
            if exc.errno in (errno.EIO, errno.EAGAIN):
                return 0
            raise

    def read_available(self) -> bytes:
        """Whatever the reader sent (commands); empty if nothing."""
        if self.master is None:
            return b""
        try:
            return os.read(self.master, 4096)
        except (BlockingIOError, OSError):
            return b""
