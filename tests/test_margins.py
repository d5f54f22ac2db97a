"""benchmarks/margins.py: the summary of the MARGIN lines that stress_realtime.sh collects."""

from __future__ import annotations

import importlib.util
from pathlib import Path

spec = importlib.util.spec_from_file_location("margins", Path(__file__).parents[1] / "benchmarks" / "margins.py")
assert spec and spec.loader
margins = importlib.util.module_from_spec(spec)
spec.loader.exec_module(margins)


def test_margins_are_summarised_and_a_tracebacks_source_line_is_skipped() -> None:
    lines = [
        "MARGIN can_slcan[fd-3200Hz] max_us=312/1000 median_us=220/-",
        "MARGIN can_slcan[fd-3200Hz] max_us=1052/1000 median_us=900/-",
        # a failing test's traceback shows the f-string that prints the line, and grep collects it too
        'MARGIN {_margin_name()} max_us={worst:.0f}/{STAMP_LIMIT_NS // 1000} "',
        "MARGIN can_slcan[fd-3200Hz] max_us=250/1000 median_us=200/-",
    ]
    out = margins.summarise(lines)
    assert len(out) == 2
    max_line = next(line for line in out if " max_us " in line)
    assert max_line.split()[:4] == ["can_slcan[fd-3200Hz]", "max_us", "runs", "3"]
    assert "lowest    250.0" in max_line and "median    312.0" in max_line and "highest   1052.0" in max_line
    assert max_line.endswith("bound 1000")
