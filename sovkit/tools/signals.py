"""Ending a long-running command cleanly on SIGINT or SIGTERM (Ctrl-C, ``kill``, systemd)."""

from __future__ import annotations

import signal
from collections.abc import Callable
from types import FrameType


def on_stop_signal(stop: Callable[[], None]) -> None:
    """Call ``stop()`` on SIGINT or SIGTERM instead of raising: the command then ends its run and reports."""

    def handler(_sig: int, _frame: FrameType | None) -> None:
        stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
