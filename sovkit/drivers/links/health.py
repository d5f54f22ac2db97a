"""What a device link counts about its connection, and its reopen-with-backoff (serial and CAN share it).

A link that fails soon after it opened (within ``healthy_s``, or before it delivered any
data: a ttyACM that ModemManager holds, a ``socket://`` peer that hangs up, a bus that goes
bus-off again at once) counts as a failed attempt, like an open that fails: the next
reopen waits, and the wait doubles up to the limit. Only a link that stayed up for
``healthy_s`` with data flowing starts the next reopen at once and resets the wait. The
event list keeps the newest ``MAX_EVENTS`` (``events_dropped`` counts the older ones), so
memory stays flat over a long drive of reconnects.
"""

from __future__ import annotations

import logging
import threading
from collections import deque
from collections.abc import Callable

from sovkit.errors import DeviceError
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)
MAX_EVENTS = 256  # newest link events kept (host ns, text)


class LinkHealth:
    """What a device link counts about its connection (serial and CAN links share it)."""

    def __init__(self, name: str, backoff: tuple[float, float], healthy_s: float = 1.0) -> None:
        self.name = name
        self.backoff = backoff
        self.healthy_ns = int(healthy_s * 1e9)
        self.disconnects = 0
        self.reconnects = 0
        self.early_failures = 0  # failed within healthy_s of opening, or before any data: backed off
        self.offline_ns = 0  # time spent unplugged
        self.events: deque[tuple[int, str]] = deque(maxlen=MAX_EVENTS)  # (host ns, what happened), newest
        self.events_dropped = 0  # older events no longer in ``events``
        self._delay = backoff[0]  # the next wait before a reopen, after a failed attempt
        self._wait_first = False  # the last open failed early: wait before reopening
        self._opened_ns: int | None = None
        self._delivered = False  # data arrived since the last open

    def link_stats(self, **extra: int) -> dict[str, float | int | str]:
        """The connection counters for a driver's ``stats()`` (``extra``: the link's own, before offline_s)."""
        return {
            "disconnects": self.disconnects,
            "reconnects": self.reconnects,
            **extra,
            "offline_s": round(self.offline_ns / 1e9, 3),
        }

    def _event(self, text: str) -> None:
        if len(self.events) == self.events.maxlen:
            self.events_dropped += 1
        self.events.append((now_ns(), text))
        log.warning("%s: %s", self.name, text)

    def _opened(self) -> None:
        """The device opened (subclasses call it at the end of ``open``)."""
        self._opened_ns = now_ns()
        self._delivered = False

    def _lost(self) -> None:
        """The open link failed: early (a failed attempt: back off) or after a healthy stretch (reset the wait)."""
        opened, self._opened_ns = self._opened_ns, None
        healthy = opened is not None and self._delivered and now_ns() - opened >= self.healthy_ns
        if healthy:
            self._delay, self._wait_first = self.backoff[0], False
        else:
            self.early_failures += 1
            self._wait_first = True

    def _wait(self, stop: threading.Event) -> bool:
        """Wait the current backoff and double it up to the limit; True if ``stop`` was set meanwhile."""
        delay = self._delay
        self._delay = min(delay * 2, self.backoff[1])
        return stop.wait(delay)

    def _reopen_with_backoff(self, open_device: Callable[[], None], stop: threading.Event, what: str) -> bool:
        """Call ``open_device`` until it stops raising DeviceError, doubling the wait up to the limit.

        After an early failure (see the module) the first attempt waits too. Counts the
        reconnect and the time offline; False if ``stop`` was set first.
        """
        t0 = now_ns()
        if self._wait_first and self._wait(stop):
            return False
        self._wait_first = False
        while not stop.is_set():
            try:
                open_device()
            except DeviceError:
                if self._wait(stop):
                    return False
                continue
            offline = now_ns() - t0
            self.reconnects += 1
            self.offline_ns += offline
            self._event(f"{what} after {offline / 1e9:.2f} s")
            return True
        return False
