"""Waiting for a fake device's next send time: sleep, then spin, so it sends on time."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from sovkit.timebase import now_ns

SPIN_NS = 300_000  # the last 0.3 ms are spun: time.sleep overshoots by ~0.1 ms here


def sleep_until(
    t_ns: int, stop: threading.Event, *, serve: Callable[[], None] | None = None, max_sleep: float = 0.05
) -> None:
    """Return at host time ``t_ns`` (or when ``stop`` is set); ``serve()`` runs before each sleep."""
    while not stop.is_set():
        remaining = t_ns - now_ns()
        if remaining <= 0:
            return
        if remaining > SPIN_NS:
            if serve is not None:
                serve()
            time.sleep(min((remaining - SPIN_NS + 50_000) / 1e9, max_sleep))
