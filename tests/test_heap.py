"""The recorder gives freed heap back: a fragmented C heap is trimmed, and its figures are in the diagnostics."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import pytest

from sovkit.acquisition import heap

FRAGMENT = textwrap.dedent(
    """
    import json
    from sovkit.acquisition import heap
    blocks = [b"x" * 100_000 for _ in range(1600)]  # 160 MB below the mmap threshold: in the heap
    kept = blocks[::16]  # a live block every 1.6 MB: the free space between them cannot be cut off the top
    del blocks
    before = heap.heap_stats()
    trimmed = heap.trim()
    after = heap.heap_stats()
    print(json.dumps({"before": before, "after": after, "trimmed": trimmed, "kept": len(kept)}))
    """
)


def test_trim_gives_a_fragmented_heap_back_to_the_system() -> None:
    proc = subprocess.run([sys.executable, "-c", FRAGMENT], capture_output=True, text=True, timeout=120, check=True)
    r = json.loads(proc.stdout)
    assert r["trimmed"] is True
    before, after = r["before"], r["after"]
    freed = 1500 * 100_000
    assert before["heap_free_bytes"] > 0.9 * freed  # fragmented: free, but still resident
    assert before["rss_bytes"] > freed
    assert after["rss_bytes"] < before["rss_bytes"] - 0.8 * freed  # trim returned the free pages
    assert after["heap_in_use_bytes"] == pytest.approx(before["heap_in_use_bytes"], rel=0.05)  # nothing live lost


def test_heap_stats_in_this_process() -> None:
    s = heap.heap_stats()
    assert s["rss_bytes"] > 0
    if heap.trim():  # glibc: the heap's figures are there too
        assert s["heap_in_use_bytes"] > 0 and s["heap_free_bytes"] >= 0
