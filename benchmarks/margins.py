"""Summarise `MARGIN name key=value/bound ...` lines printed by real-time tests.

One line per (test, key): the lowest, median and highest value over the runs beside the bound
(an upper bound for errors and latencies, a lower bound for counts and headrooms).
"""

from __future__ import annotations

import sys
from collections import defaultdict
from pathlib import Path


def summarise(lines: list[str]) -> list[str]:
    """One line per (test, key): runs, lowest, median and highest value, and the bound."""
    values: dict[tuple[str, str], list[float]] = defaultdict(list)
    bounds: dict[tuple[str, str], str] = {}
    for line in lines:
        _, name, *fields = line.split()
        parsed = []
        for f in fields:
            if "=" not in f:
                continue
            key, _, value = f.partition("=")
            measured, _, bound = value.partition("/")
            try:
                parsed.append((key, float(measured), bound))
            except ValueError:  # not a printed margin: the source of the print, in a failure's traceback
                parsed = []
                break
        for key, measured_value, bound in parsed:
            values[name, key].append(measured_value)
            bounds[name, key] = bound
    out = []
    for (name, key), v in sorted(values.items()):
        v.sort()
        bound = bounds[name, key]
        out.append(
            f"{name:20s} {key:24s} runs {len(v):3d}  lowest {v[0]:8.1f}  median {v[len(v) // 2]:8.1f}  "
            f"highest {v[-1]:8.1f}  bound {bound}"
        )
    return out


if __name__ == "__main__":
    print("\n".join(summarise(Path(sys.argv[1]).read_text().splitlines())))
