"""The disk guard: keep the output file system above a free-space floor.

Checked once a second with the rate at which the free space went down in the last seconds
(the log's own write rate, or faster when another writer fills the same disk): it warns
when the floor is less than ``warn_minutes`` away, and asks the recorder to finish before the floor is
crossed, keeping room for what the final drain still writes (the queue, the drivers'
held samples, the open chunk, the summary).

Between two ``statvfs`` readings the writer thread calls :meth:`DiskGuard.note` after every
write batch: the free space is then the last reading minus the bytes the log wrote since,
so a fast camera (27 MB/s) is stopped at the batch that reaches the floor, not up to a
second later, and :meth:`DiskGuard.fits` tells the writer when a batch would no longer fit
on the disk at all (it is shed instead of failing the log with ENOSPC). A :class:`Reserve`
file, preallocated at the start and released just before the summary is written, keeps
room for the open chunk, the indexes and the summary whatever filled the disk.

``free_space`` is injectable (a function returning free bytes), documented for tests that
fake ``statvfs``; the default is ``os.statvfs`` of the output directory (``f_bavail``:
what an unprivileged writer may still use).
"""

from __future__ import annotations

import contextlib
import os
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

FreeSpace = Callable[[], int]
STOP_MARGIN_S = 3.0  # seconds of writing the guard keeps in reserve (1 s check + drain of held samples)
RESERVE_BYTES = 1 << 20  # session summary, indexes, manifest
NOTE_MARGIN_S = 0.5  # seconds of writing the per-batch estimate keeps in reserve (stop -> drivers stopped)
RATE_MIN_SPAN_S = 0.2  # the per-batch rate needs this much time since the last reading


def statvfs_free(directory: str | Path) -> FreeSpace:
    """Free bytes of the file system holding ``directory``."""
    d = str(directory)

    def free() -> int:
        st = os.statvfs(d)
        return st.f_bavail * st.f_frsize

    return free


@dataclass
class DiskState:
    """The guard's last reading."""

    free_bytes: int = -1
    rate_bps: float = 0.0
    minutes_left: float | None = None  # to the floor at the current rate; None while nothing is written
    warning: str = ""
    stop: bool = False


class DiskGuard:
    """``check(now_ns, bytes_written, pending_bytes)`` once a second."""

    def __init__(
        self,
        free_space: FreeSpace,
        *,
        min_free_bytes: int,
        warn_minutes: float,
        chunk_size: int,
        window_s: float = 10.0,
    ) -> None:
        self.free_space = free_space
        self.floor = min_free_bytes
        self.warn_minutes = warn_minutes
        self.chunk_size = chunk_size
        self.window_ns = int(window_s * 1e9)
        self._history: deque[tuple[int, int, int]] = deque()  # (time, bytes written, free bytes)
        self._lock = threading.Lock()  # check() on the main thread, note() on the writer thread
        self._last: tuple[int, int, int] | None = None  # the last reading: (time, bytes written, free bytes)
        self.estimate = -1  # free bytes now: the last reading minus what the log wrote since (-1: unknown)
        self.state = DiskState()

    def check(self, now_ns: int, bytes_written: int, pending_bytes: int) -> DiskState:
        """Read the free space, update the rate, decide warning and stop."""
        with self._lock:
            state = self._check(now_ns, bytes_written, pending_bytes)
            if self.state.stop and not state.stop:  # a stop the writer's estimate decided stays
                state = DiskState(state.free_bytes, state.rate_bps, state.minutes_left, self.state.warning, True)
            self.state = state
            return state

    def note(self, now_ns: int, bytes_written: int, pending_bytes: int) -> bool:
        """After a write batch: update the free-space estimate; True when the drive must stop now."""
        with self._lock:
            if self._last is None or self.state.stop:
                return self.state.stop
            t0, b0, f0 = self._last
            if f0 < 0:
                return False
            free = f0 - max(0, bytes_written - b0)
            self.estimate = free
            span = (now_ns - t0) / 1e9
            rate = self.state.rate_bps
            if span >= RATE_MIN_SPAN_S:
                rate = max(rate, (bytes_written - b0) / span)
            reserve = rate * NOTE_MARGIN_S + pending_bytes + self.chunk_size + RESERVE_BYTES
            headroom = free - self.floor
            if headroom > reserve:
                return False
            warning = f"disk: ~{free / 1e9:.2f} GB free, floor {self.floor / 1e9:.2f} GB reached: finishing"
            minutes = headroom / rate / 60 if rate > 0 else None
            self.state = DiskState(free, rate, minutes, warning, True)
            return True

    def fits(self, nbytes: int) -> bool:
        """Whether ``nbytes`` more still fit on the disk by the estimate (the reserve file aside)."""
        return self.estimate < 0 or nbytes + self.chunk_size <= self.estimate

    def _check(self, now_ns: int, bytes_written: int, pending_bytes: int) -> DiskState:
        h, err = self._history, ""
        try:
            free = int(self.free_space())
        except OSError as exc:
            free = -1
            err = f"free space unknown ({exc.strerror or exc})"
        h.append((now_ns, bytes_written, free))
        self._last = (now_ns, bytes_written, free)
        self.estimate = free
        while len(h) > 2 and now_ns - h[0][0] > self.window_ns:
            h.popleft()
        (t0, b0, f0), (t1, b1, f1) = h[0], h[-1]
        span = (t1 - t0) / 1e9
        rate = (b1 - b0) / span if span > 0 else 0.0
        if span > 0 and f0 >= 0 and f1 >= 0:  # another writer on the same disk uses the same floor
            rate = max(rate, (f0 - f1) / span)
        if free < 0:
            return DiskState(-1, rate, None, err)
        headroom = free - self.floor
        minutes = headroom / rate / 60 if rate > 0 else None
        reserve = rate * STOP_MARGIN_S + pending_bytes + self.chunk_size + RESERVE_BYTES
        stop = headroom <= reserve
        warning = ""
        if stop:
            warning = f"disk: {free / 1e9:.2f} GB free, floor {self.floor / 1e9:.2f} GB reached: finishing"
        elif minutes is not None and minutes < self.warn_minutes:
            warning = f"disk: {free / 1e9:.2f} GB free, floor in {minutes:.1f} min at {rate / 1e6:.1f} MB/s"
        return DiskState(free, rate, minutes, warning, stop)


class Reserve:
    """A preallocated file beside the log that holds room for its end; :meth:`release` frees it."""

    def __init__(self, directory: str | Path, name: str, nbytes: int) -> None:
        self.path = Path(directory) / f".{name}.sov-reserve"
        self.nbytes = 0
        try:  # one left by a killed drive of the same name is reused
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        except OSError:  # a read-only or full directory: nothing reserved
            return
        try:
            try:
                os.posix_fallocate(fd, 0, nbytes)
            except (AttributeError, OSError):  # no fallocate here: write the zeros
                os.ftruncate(fd, 0)
                block = b"\0" * 65536
                for _ in range(0, nbytes, len(block)):
                    os.write(fd, block)
            self.nbytes = nbytes
        except OSError:  # not even the reserve fits: the guard stops the drive at its first check
            self.nbytes = 0
        finally:
            os.close(fd)
        if not self.nbytes:
            self.release()

    def release(self) -> None:
        """Give the room back (idempotent)."""
        with contextlib.suppress(OSError):
            self.path.unlink()
