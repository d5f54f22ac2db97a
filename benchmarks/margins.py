"""Summarise `MARGIN name key=value/bound ...` lines printed by real-time tests (worst per key)."""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path


def summarise(lines: list[str]) -> list[str]:
    """One line per (test, key): runs, median and worst value against the bound."""
    values: dict[tuple[str, str], list[float]] = defaultdict(list)
    bounds: dict[tuple[str, str], str] = {}
    for line in lines:
        _, name, *fields = line.split()
        for f in fields:
            key, _, value = f.partition("=")
            measured, _, bound = value.partition("/")
            values[name, key].append(float(measured))
            bounds[name, key] = bound
    out = []
    for (name, key), v in sorted(values.items()):
        v.sort()
        bound = bounds[name, key]
        median, worst = v[len(v) // 2], v[-1]
        out.append(f"{name:32s} {key:24s} runs {len(v):3d}  median {median:8.1f}  worst {worst:8.1f}  bound {bound}")
    return out


if __name__ == "__main__":
    print("\n".join(summarise(Path(sys.argv[1]).read_text().splitlines())))
