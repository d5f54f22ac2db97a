"""The recorder's own memory: RSS, the C heap in use and free, and giving freed heap back.

Camera frames (tens to hundreds of kB) and 1 MB chunk buffers are freed in another order
than they were made, from several threads; glibc keeps the freed pages inside its arenas,
so over an hour the RSS of a recorder drifts above what it holds. :func:`trim` (glibc's
``malloc_trim(0)``, which returns every whole free page) is called by the recorder every
:data:`TRIM_PERIOD_S`; elsewhere (musl, macOS) it does nothing and says so.

:func:`tune` keeps the megabyte buffers of the write path (a chunk's records, its compressed
copy) inside the heap: glibc's default serves them with ``mmap`` and gives them back on
``free``, so every chunk faulted in ~600 fresh pages (~2.4 MB zeroed by the kernel, a
quarter of the writer's CPU). With the periodic trim the RSS stays as flat as before.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from functools import cache

TRIM_PERIOD_S = 30.0
M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters
MMAP_THRESHOLD = 32 << 20  # allocations below this come from the heap (glibc's largest setting on 64-bit)
TRIM_THRESHOLD = 128 << 20  # free heap top kept between trims (trim() gives it back every TRIM_PERIOD_S)
_PAGE = os.sysconf("SC_PAGE_SIZE") if hasattr(os, "sysconf") else 4096


class _MallInfo2(ctypes.Structure):
    _fields_ = [
        (name, ctypes.c_size_t)
        for name in (
            "arena",
            "ordblks",
            "smblks",
            "hblks",
            "hblkhd",
            "usmblks",
            "fsmblks",
            "uordblks",
            "fordblks",
            "keepcost",
        )
    ]


@cache
def _libc() -> ctypes.CDLL | None:
    name = ctypes.util.find_library("c")
    if name is None:
        return None
    try:
        libc = ctypes.CDLL(name)
    except OSError:
        return None
    if not hasattr(libc, "malloc_trim") or not hasattr(libc, "mallinfo2"):  # glibc >= 2.33
        return None
    libc.mallinfo2.restype = _MallInfo2
    libc.malloc_trim.argtypes = [ctypes.c_size_t]
    libc.malloc_trim.restype = ctypes.c_int
    libc.mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
    libc.mallopt.restype = ctypes.c_int
    return libc


def tune() -> bool:
    """Serve buffers below 32 MB from the heap and keep its free top between trims; False where it cannot."""
    libc = _libc()
    if libc is None:
        return False
    return bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD) and libc.mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))


def trim() -> bool:
    """Give the C heap's free pages back to the system; False where the C library cannot."""
    libc = _libc()
    if libc is None:
        return False
    libc.malloc_trim(0)
    return True


def rss_bytes() -> int:
    """Resident set size of this process (0 where /proc is missing)."""
    try:
        with open("/proc/self/statm", "rb") as f:
            return int(f.read().split()[1]) * _PAGE
    except (OSError, IndexError, ValueError):
        return 0


def heap_stats() -> dict[str, int]:
    """``rss_bytes``, and with glibc the heap's ``heap_in_use_bytes`` / ``heap_free_bytes`` (all arenas)."""
    out = {"rss_bytes": rss_bytes()}
    libc = _libc()
    if libc is not None:
        m = libc.mallinfo2()
        out["heap_in_use_bytes"] = int(m.uordblks + m.hblkhd)
        out["heap_free_bytes"] = int(m.fordblks)
    return out
