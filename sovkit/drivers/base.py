"""What every driver provides, and a threaded base class for transports that block."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

from sovkit.record import Record, TopicSpec

Emit = Callable[[Sequence[Record]], None]
log = logging.getLogger(__name__)


@runtime_checkable
class Driver(Protocol):
    """A device driver as the recorder sees it."""

    name: str

    def describe(self) -> list[TopicSpec]:
        """Topics and schemas this driver will publish (before the first record)."""

    def open(self) -> None:
        """Open the device; raise DeviceError with a clear message if it is not there."""

    def start(self, emit: Emit) -> None:
        """Begin streaming records to ``emit`` from a background thread."""

    def stop(self) -> None:
        """Stop, flush what is pending to ``emit`` and release the device."""

    def stats(self) -> dict[str, float | int | str]:
        """Counters for diagnostics and the session summary."""


class ThreadedDriver:
    """Runs ``self.run(stop_event)`` in a supervised daemon thread.

    An exception out of ``run`` is logged, counted (``crashes``, ``failure`` while the
    driver is down, ``last_failure``) and ``run`` is started again after a backoff that
    doubles up to ``restart_backoff[1]``, for as long as the recording goes on. ``stop``
    waits ``stop_timeout_s`` for the thread; if it is still running then, ``stop_timed_out``
    is set and the recorder counts what it emits later as lost.
    """

    name: str
    restart_backoff: tuple[float, float] = (0.1, 5.0)
    stop_timeout_s: float = 5.0

    def __init__(self, name: str) -> None:
        self.name = name
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._emit: Emit | None = None
        self.failure: str = ""  # set while the driver thread is down after a crash
        self.last_failure: str = ""
        self.crashes = 0
        self.restarts = 0
        self.stop_timed_out = False

    def start(self, emit: Emit) -> None:
        """Start the reader thread."""
        self._emit = emit
        self._thread = threading.Thread(target=self._main, name=f"sov-{self.name}", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        delay, limit = self.restart_backoff
        while True:
            try:
                self.run(self._stop)
            except Exception as exc:  # a driver bug must not end the device's stream silently
                self.crashes += 1
                self.failure = self.last_failure = f"{type(exc).__name__}: {exc}"
                log.exception(
                    "%s: driver thread failed (crash %d); restarting in %.1f s", self.name, self.crashes, delay
                )
            else:
                return
            if self._stop.wait(delay):
                return
            delay = min(delay * 2, limit)
            self.restarts += 1
            self.failure = ""

    def run(self, stop: threading.Event) -> None:
        """Read until ``stop`` is set (subclasses)."""
        raise NotImplementedError

    def stop(self) -> None:
        """Ask the thread to finish and wait for it (``stop_timeout_s``)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=self.stop_timeout_s)
            if self._thread.is_alive():
                self.stop_timed_out = True
                log.warning("%s: driver thread still running %.1f s after stop", self.name, self.stop_timeout_s)

    def emit(self, records: Sequence[Record]) -> None:
        """Hand records to the recorder."""
        if records and self._emit is not None:
            self._emit(records)

    def supervision_stats(self) -> dict[str, float | int | str]:
        """Crash, restart and stop counters (every threaded driver adds them to its stats)."""
        out: dict[str, float | int | str] = {"crashes": self.crashes, "restarts": self.restarts}
        if self.last_failure:
            out["last_failure"] = self.last_failure
        if self.failure:
            out["failure"] = self.failure
        if self.stop_timed_out:
            out["stop_timed_out"] = 1
        return out
