"""The disk guard: keep the output file system above a free-space floor.

Checked once a second with the rate at which the free space went down in the last seconds
(the log's own write rate, or faster when another writer fills the same disk): it warns
when the floor is less than ``warn_minutes`` away, and asks the recorder to finish before the floor is
crossed, keeping room for what the final drain still writes (the queue, the drivers'
held samples, the open chunk, the summary).

``free_space`` is injectable (a function returning free bytes), documented for tests that
fake ``statvfs``; the default is ``os.statvfs`` of the output directory (``f_bavail``:
what an unprivileged writer may still use).
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

FreeSpace = Callable[[], int]
STOP_MARGIN_S = 3.0  # seconds of writing the guard keeps in reserve (1 s check + drain of held samples)
RESERVE_BYTES = 1 << 20  # session summary, indexes, manifest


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
        self.state = DiskState()

    def check(self, now_ns: int, bytes_written: int, pending_bytes: int) -> DiskState:
        """Read the free space, update the rate, decide warning and stop."""
        h, err = self._history, ""
        try:
            free = int(self.free_space())
        except OSError as exc:
            free = -1
            err = f"free space unknown ({exc.strerror or exc})"
        h.append((now_ns, bytes_written, free))
        while len(h) > 2 and now_ns - h[0][0] > self.window_ns:
            h.popleft()
        (t0, b0, f0), (t1, b1, f1) = h[0], h[-1]
        span = (t1 - t0) / 1e9
        rate = (b1 - b0) / span if span > 0 else 0.0
        if span > 0 and f0 >= 0 and f1 >= 0:  # another writer on the same disk uses the same floor
            rate = max(rate, (f0 - f1) / span)
        if free < 0:
            self.state = DiskState(-1, rate, None, err)
            return self.state
        headroom = free - self.floor
        minutes = headroom / rate / 60 if rate > 0 else None
        reserve = rate * STOP_MARGIN_S + pending_bytes + self.chunk_size + RESERVE_BYTES
        stop = headroom <= reserve
        warning = ""
        if stop:
            warning = f"disk: {free / 1e9:.2f} GB free, floor {self.floor / 1e9:.2f} GB reached: finishing"
        elif minutes is not None and minutes < self.warn_minutes:
            warning = f"disk: {free / 1e9:.2f} GB free, floor in {minutes:.1f} min at {rate / 1e6:.1f} MB/s"
        self.state = DiskState(free, rate, minutes, warning, stop)
        return self.state
