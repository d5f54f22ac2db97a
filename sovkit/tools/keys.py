"""Labels while driving: single keypresses on the terminal change road type and lighting.

``1``-``9``: the rig's ``labels.road_types`` in order; ``d``/``n``: day/night; space: an
event marker (a label with text ``event <n>`` at the keypress time); ``?``: help. Each
change is a ``/sov/labels`` record stamped with the host time of the keypress; a key
pressed after the drive ended is refused with a note (it could not be in the log).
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
        self._saved: tuple[int, list[Any]] | None = None

    def help(self) -> str:
        """The key list."""
        types = ", ".join(f"{i} {t}" for i, t in enumerate(self.road_types, start=1))
        return HELP.format(n=len(self.road_types), types=types)

    def handle(self, key: str) -> None:
        """Act on one key."""
        if key.isdigit() and 1 <= int(key) <= len(self.road_types):
            road = self.road_types[int(key) - 1]
            self._noted(self.recorder.set_label(road_type=road), f"label: road {road}")
        elif key in ("d", "n"):
            light = "day" if key == "d" else "night"
            self._noted(self.recorder.set_label(lighting=light), f"label: lighting {light}")
        elif key == " ":
            n = self.events + 1
            rec = self.recorder.set_label(text=f"event {n}")
            if rec is None:
                self.note(f"event {n} not recorded: the drive has ended")
            else:
                self.events = n
                self.note(f"event {n} marked at {rec.log_time} ns")
        elif key == "?":
            self.note(self.help())

    def _noted(self, rec: Any, line: str) -> None:
        self.note(line if rec is not None else f"{line} not recorded: the drive has ended")

    def start(self, stream: IO[str]) -> bool:
        """Put the tty ``stream`` in cbreak mode and read keys in a thread; False when it is not a terminal.

        The mode is set before this returns, so a key typed from then on arrives alone
        (no Enter needed) and is stamped when it is typed.
        """
        if not stream.isatty():
            return False
        fd = stream.fileno()
        try:
            self._saved = (fd, termios.tcgetattr(fd))
            tty.setcbreak(fd)
        except termios.error:
            return False
        self._thread = threading.Thread(target=self._read, args=(fd,), name="sov-keys", daemon=True)
        self._thread.start()
        return True

    def _read(self, fd: int) -> None:
        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            try:
                data = os.read(fd, 32)
            except OSError:  # the terminal went away (hang-up): no more keys, the drive goes on
                return
            if not data:
                return
            for ch in data.decode("utf-8", "ignore"):
                self.handle(ch)

    def stop(self) -> None:
        """Stop reading and restore the terminal."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
        if self._saved is not None:
            fd, old = self._saved
            with contextlib.suppress(termios.error):
                termios.tcsetattr(fd, termios.TCSADRAIN, old)
            self._saved = None
