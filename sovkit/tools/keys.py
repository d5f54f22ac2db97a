"""Labels while driving: single keypresses on the terminal change road type and lighting.

``1``-``9``: the rig's ``labels.road_types`` in order; ``d``/``n``: day/night; space: an
event marker (a label with text ``event <n>`` at the keypress time); ``?``: help. Each
change is a ``/sov/labels`` record stamped with the host time of the keypress.
:class:`KeyLabels` reads a tty in cbreak mode from its own thread (restored at the end);
:meth:`KeyLabels.handle` is the whole mapping, so it is the same for tests and operators.
"""

from __future__ import annotations

import contextlib
import os
import select
import termios
import threading
import tty
from collections.abc import Callable
from typing import IO, Any

HELP = "keys: 1-{n} road type ({types}), d day, n night, space event marker, ? help"


class KeyLabels:
    """Map keys to ``recorder.set_label``; ``note(line)`` echoes each change."""

    def __init__(self, recorder: Any, road_types: list[str], note: Callable[[str], None]) -> None:
        self.recorder = recorder
        self.road_types = road_types
        self.note = note
        self.events = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def help(self) -> str:
        """The key list."""
        types = ", ".join(f"{i} {t}" for i, t in enumerate(self.road_types, start=1))
        return HELP.format(n=len(self.road_types), types=types)

    def handle(self, key: str) -> None:
        """Act on one key."""
        if key.isdigit() and 1 <= int(key) <= len(self.road_types):
            road = self.road_types[int(key) - 1]
            self.recorder.set_label(road_type=road)
            self.note(f"label: road {road}")
        elif key in ("d", "n"):
            light = "day" if key == "d" else "night"
            self.recorder.set_label(lighting=light)
            self.note(f"label: lighting {light}")
        elif key == " ":
            self.events += 1
            rec = self.recorder.set_label(text=f"event {self.events}")
            self.note(f"event {self.events} marked at {rec.log_time} ns")
        elif key == "?":
            self.note(self.help())

    def start(self, stream: IO[str]) -> bool:
        """Read keys from ``stream`` (a tty) in a thread; False when it is not a terminal."""
        if not stream.isatty():
            return False
        fd = stream.fileno()
        self._thread = threading.Thread(target=self._read, args=(fd,), name="sov-keys", daemon=True)
        self._thread.start()
        return True

    def _read(self, fd: int) -> None:
        old = termios.tcgetattr(fd)
        try:
            tty.setcbreak(fd)
            while not self._stop.is_set():
                ready, _, _ = select.select([fd], [], [], 0.1)
                if not ready:
                    continue
                data = os.read(fd, 32)
                if not data:
                    return
                for ch in data.decode("utf-8", "ignore"):
                    self.handle(ch)
        finally:
            with contextlib.suppress(termios.error):
                termios.tcsetattr(fd, termios.TCSADRAIN, old)

    def stop(self) -> None:
        """Stop reading and restore the terminal."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
