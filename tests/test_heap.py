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


CHURN = textwrap.dedent(
    """
    import json, resource, sys
    from sovkit.acquisition import heap
    if sys.argv[1] == "tuned":
        assert heap.tune()
    parts = [bytes([i % 251]) * 331 for i in range(3200)]  # a chunk's records, ~1 MB

    def faults_per_chunk():
        r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        for _ in range(40):  # join, then a copy of it (the compressed chunk), both freed: as the writer does
            data = b"".join(parts)
            copy = bytes(bytearray(data))
            del data, copy
        return (resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0) / 40

    faults_per_chunk()  # glibc's dynamic threshold has moved once
    faults = faults_per_chunk()
    before = heap.heap_stats()["rss_bytes"]
    heap.trim()
    print(json.dumps({"faults": faults, "rss": before, "rss_trimmed": heap.heap_stats()["rss_bytes"]}))
    """
)


@pytest.mark.skipif(not heap.trim(), reason="glibc only")
def test_tune_keeps_megabyte_buffers_in_the_heap_and_trim_still_returns_them() -> None:
    def run(mode: str) -> dict[str, float]:
        out = subprocess.run(
            [sys.executable, "-c", CHURN, mode], capture_output=True, text=True, timeout=120, check=True
        )
        return json.loads(out.stdout)  # type: ignore[no-any-return]

    plain, tuned = run("plain"), run("tuned")
    assert plain["faults"] > 200  # ~1 MB of fresh pages a buffer: what the writer paid each chunk
    assert tuned["faults"] < 20  # the same pages again and again
    assert tuned["rss_trimmed"] < tuned["rss"] - (1 << 20)  # the kept top goes back at the periodic trim
