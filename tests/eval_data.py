"""A small simulated dataset for the evaluation tests: four road types at one speed, train and test per road.

The trainer's datasets (tests/vtsyn_data.py) drive each road at its own speed and put a whole
drive in one split; a road-type classifier would then learn the speed (docs/physics.md §5)
and there would be no test windows. Here every road is driven at 8 m/s, and each road's
stretch is split along the way: the first 55% train, 20 m excluded (windows are 19.4 m long,
so none overlaps a test window), the rest test.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from tests.vtsyn_data import _run

SCENARIO = """
scenario: eval-test
seed: 3
route:
  - {road: asphalt, length: 110, lighting: day}
  - {road: gravel, length: 110, lighting: day}
  - {road: muddy, length: 110, lighting: day}
  - {road: brick, length: 110, lighting: night}
speed:
  - {phase: stop, duration: 1}
  - {phase: accelerate, to: 8.0, accel: 2.0}
  - {phase: cruise, distance: 440}
  - {phase: stop, duration: 1}
camera: {width: 160, height: 90, fps: 30}
"""
LENGTH = 256


def resplit(root: Path, train: float = 0.55, gap_m: float = 20.0) -> None:
    """Rewrite index.parquet's split column: per road, train first, a gap, then test."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(root / "index.parquet")
    rows = table.to_pylist()
    for road in {r["road_type"] for r in rows}:
        mine = [r for r in rows if r["road_type"] == road]
        cut = sorted(r["s0_m"] for r in mine)[int(train * len(mine))]
        for r in mine:
            r["split"] = "train" if r["s0_m"] < cut else "excluded" if r["s0_m"] < cut + gap_m else "test"
    pq.write_table(pa.Table.from_pylist(rows, schema=table.schema), root / "index.parquet")


def make_eval_dataset(root: Path) -> Path:
    """Simulate (~50 s of drive), align (1 m keyframes, 256 points) and split."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "scenario.yaml").write_text(SCENARIO)
    log, out = root / "drive.mcap", root / "ds"
    _run(["simulate", str(root / "scenario.yaml"), "--out", str(log), "-q"])
    _run(["align", str(log), "--out", str(out), "--length", str(LENGTH), "--keyframe-every", "1", "-q"])
    resplit(out)
    return out


def shortened(packaged: Path, out: Path, epochs: dict[str, int], sections: dict[str, dict[str, Any]] | None = None,
              **top: Any) -> Path:  # fmt: skip
    """A packaged tiny config with fewer epochs (and other ``sections`` keys) per section; model sizes unchanged."""
    data = yaml.safe_load(packaged.read_text())
    for section, n in epochs.items():
        data[section]["train"]["epochs"] = n
    for section, keys in (sections or {}).items():
        data[section].update(keys)
    data.update(top)
    out.write_text(yaml.safe_dump(data, sort_keys=False))
    return out
