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
    """Runs ``self.run(stop_event)`` in a daemon thread; errors are logged and counted."""

    name: str

    def __init__(self, name: str) -> None:
        self.name = name
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._emit: Emit | None = None
        self.failure: str = ""

    def start(self, emit: Emit) -> None:
        """Start the reader thread."""
        self._emit = emit
        self._thread = threading.Thread(target=self._main, name=f"sov-{self.name}", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        try:
            self.run(self._stop)
        except Exception as exc:  # a driver bug must not kill the recording silently
            self.failure = f"{type(exc).__name__}: {exc}"
            log.exception("%s: driver thread failed", self.name)

    def run(self, stop: threading.Event) -> None:
        """Read until ``stop`` is set (subclasses)."""
        raise NotImplementedError

    def stop(self) -> None:
        """Ask the thread to finish and wait for it."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    def emit(self, records: Sequence[Record]) -> None:
        """Hand records to the recorder."""
        if records and self._emit is not None:
            self._emit(records)
