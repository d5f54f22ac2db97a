"""What a device link counts about its connection, and its reopen-with-backoff (serial and CAN share it)."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable

from sovkit.errors import DeviceError
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)


class LinkHealth:
    """What a device link counts about its connection (serial and CAN links share it)."""

    def __init__(self, name: str, backoff: tuple[float, float]) -> None:
        self.name = name
        self.backoff = backoff
        self.disconnects = 0
        self.reconnects = 0
        self.offline_ns = 0  # time spent unplugged
        self.events: list[tuple[int, str]] = []  # (host ns, what happened)

    def link_stats(self, **extra: int) -> dict[str, float | int | str]:
        """The connection counters for a driver's ``stats()`` (``extra``: the link's own, before offline_s)."""
        return {
            "disconnects": self.disconnects,
            "reconnects": self.reconnects,
            **extra,
            "offline_s": round(self.offline_ns / 1e9, 3),
        }

    def _event(self, text: str) -> None:
        self.events.append((now_ns(), text))
        log.warning("%s: %s", self.name, text)

    def _reopen_with_backoff(self, open_device: Callable[[], None], stop: threading.Event, what: str) -> bool:
        """Call ``open_device`` until it stops raising DeviceError, doubling the wait up to the limit.

        Counts the reconnect and the time offline; False if ``stop`` was set first.
        """
        delay, limit = self.backoff
        t0 = now_ns()
        while not stop.is_set():
            try:
                open_device()
            except DeviceError:
                stop.wait(delay)
                delay = min(delay * 2, limit)
                continue
            offline = now_ns() - t0
            self.reconnects += 1
            self.offline_ns += offline
            self._event(f"{what} after {offline / 1e9:.2f} s")
            return True
        return False
