"""Payloads of chosen messages of one topic, chunk by chunk (camera JPEGs of the keyframes).

Alignment reads a log's streams once with only the message headers of the camera topic
(times, sequence), picks its keyframes, then walks the log again and takes just the payloads
of those frames: memory holds one chunk of the log and the frames picked from it, never
every JPEG of a drive (a log of at most ``streams.INLINE_JPEG_BYTES`` keeps its JPEGs from
the first pass and needs no second one). Messages are counted in the same file order as
:func:`sovkit.alignment.mcap_fast.read_topics` lists them.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np
import numpy.typing as npt

from sovkit.alignment.mcap_fast import _lengths, _Reader, walk
from sovkit.schemas.mcap_layout import MSG_HEADER_SIZE


class _Picker(_Reader):
    """A reader that keeps the payloads of the wanted message numbers of one topic."""

    def __init__(self, topic: str, wanted: npt.NDArray[np.int64]) -> None:
        super().__init__({topic}, {})
        self.numbers = wanted  # sorted message numbers (file order within the topic)
        self.seen = 0
        self.picked: list[tuple[int, bytes]] = []

    def _add(
        self,
        ch: int,
        records: bytes,
        buf: npt.NDArray[np.uint8],
        off: npt.NDArray[np.int64],
        lengths: npt.NDArray[np.int64] | None = None,
    ) -> None:
        first, n = self.seen, len(off)
        self.seen += n
        lo, hi = np.searchsorted(self.numbers, [first, first + n])
        if hi <= lo:
            return
        local = self.numbers[lo:hi] - first
        sel = off[local]
        sizes = (_lengths(buf, sel) if lengths is None else lengths[local]) - (MSG_HEADER_SIZE - 9)
        for k, a, size in zip(self.numbers[lo:hi].tolist(), sel.tolist(), sizes.tolist(), strict=True):
            self.picked.append((k, records[a + MSG_HEADER_SIZE : a + MSG_HEADER_SIZE + size]))


def iter_payloads(path: str | Path, topic: str, numbers: Iterable[int]) -> Iterator[tuple[int, bytes]]:
    """(message number, payload) of the given message numbers of ``topic``, in file order."""
    wanted = np.unique(np.fromiter(numbers, dtype=np.int64))
    if not len(wanted):
        return
    picker = _Picker(topic, wanted)
    for _ in walk(Path(path), picker):
        if picker.picked:
            yield from picker.picked
            picker.picked = []
        if picker.seen > wanted[-1]:
            return
    yield from picker.picked
