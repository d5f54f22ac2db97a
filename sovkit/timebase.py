"""The host timeline: realtime anchored once, advanced by the monotonic clock (int ns)."""

from __future__ import annotations

import time


class HostTimebase:
    """Wall-clock nanoseconds that never jump: ``anchor_realtime + (monotonic - anchor_mono)``.

    NTP steps after the anchor do not reach the timeline, so times inside one log are
    monotone and their differences are true elapsed time.
    """

    __slots__ = ("anchor_monotonic_ns", "anchor_realtime_ns")

    def __init__(self) -> None:
        mono_before = time.monotonic_ns()
        real = time.time_ns()
        mono_after = time.monotonic_ns()
        self.anchor_monotonic_ns = (mono_before + mono_after) // 2
        self.anchor_realtime_ns = real

    def now_ns(self) -> int:
        """Current host time in ns."""
        return self.anchor_realtime_ns + (time.monotonic_ns() - self.anchor_monotonic_ns)

    def from_monotonic(self, monotonic_ns: int) -> int:
        """Map a CLOCK_MONOTONIC reading (e.g. a V4L2 buffer time) onto the timeline."""
        return self.anchor_realtime_ns + (monotonic_ns - self.anchor_monotonic_ns)


HOST = HostTimebase()
"""The process-wide timeline, anchored when sovkit is first imported."""


def now_ns() -> int:
    """Current time on the process-wide host timeline."""
    return HOST.now_ns()
