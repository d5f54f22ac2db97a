"""The recorder's queue: bounded in bytes, shed by priority, every drop counted per topic.

Drivers put batches from their reader threads and never wait: :meth:`RecordQueue.put`
takes a lock for a few list operations and returns. Three classes of records:

* ``KEEP``: raw device bytes/frames, ``/diagnostics``, ``/sov/labels``. Never dropped. When
  they do not fit, queued camera frames and then queued decoded records are evicted to make
  room; only if nothing is left to evict does the queue grow past its bound (by raw bytes
  alone, a few kB/s per device).
* ``DECODED``: decoded samples (tire Imu, GNSS fix, ...). Admitted after evicting queued
  camera frames; dropped when they still do not fit.
* ``CAMERA``: camera images. Admitted only when they fit; shed first.

The writer takes ``KEEP`` first (raw first), then ``DECODED``, then ``CAMERA``; the order of
records within each topic is kept.
"""

from __future__ import annotations

import threading
from collections import Counter, deque
from collections.abc import Callable, Sequence

from sovkit.record import DATA, TOPIC, Record

KEEP, DECODED, CAMERA = 0, 1, 2
CLASS_NAMES = ("keep", "decoded", "camera")
RECORD_OVERHEAD = 96  # bytes a queued Record costs beside its payload (object, list slot)


def default_class(topic: str) -> int:
    """Priority class of a topic by the project's topic names (see DESIGN.md)."""
    if topic.endswith("/raw") or topic in ("/diagnostics", "/sov/labels", "/gnss/nmea") or topic.endswith("/nmea"):
        return KEEP
    if topic.startswith("/camera/") and topic.endswith("/compressed"):
        return CAMERA
    return DECODED


def size_of(records: Sequence[Record]) -> int:
    """Bytes a batch holds in the queue."""
    return sum(map(len, map(DATA, records))) + RECORD_OVERHEAD * len(records)


class RecordQueue:
    """``put(batch)`` from any thread; ``take()`` from the writer thread."""

    def __init__(self, max_bytes: int, classify: Callable[[str], int] = default_class) -> None:
        if max_bytes <= 0:
            raise ValueError(f"max_bytes {max_bytes}: expected > 0")
        self.max_bytes = max_bytes
        self.classify = classify
        self._classes: dict[str, int] = {}
        self._q: tuple[deque[tuple[list[Record], int]], ...] = (deque(), deque(), deque())
        self._cond = threading.Condition(threading.Lock())
        self.bytes = 0
        self.peak_bytes = 0
        self.dropped: Counter[str] = Counter()  # topic -> records dropped
        self.dropped_bytes = 0
        self.accepted: Counter[str] = Counter()
        self.closed = False

    def class_of(self, topic: str) -> int:
        """Priority class of ``topic`` (cached)."""
        c = self._classes.get(topic)
        if c is None:
            c = self._classes[topic] = self.classify(topic)
        return c

    def put(self, records: Sequence[Record]) -> None:
        """Queue a batch, shedding by priority; never blocks for longer than the lock."""
        if not records:
            return
        topics = set(map(TOPIC, records))  # a driver's batch holds a few topics
        classes = {t: self.class_of(t) for t in topics}
        if len(set(classes.values())) == 1:
            split = [(next(iter(classes.values())), list(records))]
        else:
            split = [(c, [r for r in records if classes[r.topic] == c]) for c in sorted(set(classes.values()))]
        with self._cond:
            for cls, batch in split:
                self._admit(cls, batch)
            self.peak_bytes = max(self.peak_bytes, self.bytes)
            self._cond.notify()

    def _admit(self, cls: int, batch: list[Record]) -> None:
        n = size_of(batch)
        if cls < CAMERA:
            for victim in range(CAMERA, cls, -1):  # evict lower classes, oldest first
                q = self._q[victim]
                while q and self.bytes + n > self.max_bytes:
                    old, old_n = q.popleft()
                    self.bytes -= old_n
                    self._drop(old, old_n)
        if cls != KEEP and self.bytes + n > self.max_bytes:
            self._drop(batch, n)
            return
        self._q[cls].append((batch, n))
        self.bytes += n
        self.accepted.update(map(TOPIC, batch))

    def _drop(self, batch: list[Record], n: int) -> None:
        self.dropped.update(map(TOPIC, batch))
        self.dropped_bytes += n

    def take_some(self, timeout: float, max_bytes: int) -> list[Record]:
        """Up to about ``max_bytes`` of records (raw first), so a slow writer keeps shedding live."""
        with self._cond:
            if not self.bytes and not self.closed:
                self._cond.wait(timeout)
            out: list[Record] = []
            taken = 0
            for q in self._q:
                while q and (taken < max_bytes or not out):
                    batch, n = q.popleft()
                    out.extend(batch)
                    taken += n
            self.bytes -= taken
            return out

    def unaccept(self, records: Sequence[Record]) -> None:
        """Count records taken by the writer but never written (a write error) as dropped."""
        with self._cond:
            self._drop(list(records), size_of(records))

    def close(self) -> None:
        """Wake the writer for the final drain."""
        with self._cond:
            self.closed = True
            self._cond.notify_all()

    def empty(self) -> bool:
        """Nothing queued."""
        with self._cond:
            return not any(self._q)

    def drops(self) -> dict[str, int]:
        """Records dropped per topic (a copy)."""
        with self._cond:
            return dict(self.dropped)
