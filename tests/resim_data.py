"""One short scenario (4.5 s of drive) simulated twice (from two folders, default start time) and each log aligned
into its own dataset: shared by the reproducibility test and the dataset-card tests."""

from __future__ import annotations

from pathlib import Path

import pytest

from sovkit.tools.cli import main
from tests.conftest import shared

SCENARIO = """
scenario: resim
seed: 11
route:
  - {road: asphalt, length: 15, lighting: day}
  - {road: gravel, length: 40, lighting: night}
speed:
  - {phase: accelerate, to: 9.0, accel: 6.0}
  - {phase: cruise, distance: 25}
camera: {width: 64, height: 36, fps: 30}
"""
# short windows (0.6-5 m ahead) so a 4 s drive gives pairs; split by 8 m segments so one drive spreads
# over several splits (each segment's split is a hash of the log's sha256 and the segment)
ALIGN_CONFIG = """
window: {d_far: 5.0, length: 256, keyframe_every_m: 1.0}
split: {by: segment, segment_m: 8.0, val: 0.3, test: 0.3}
"""


def _build(root: Path) -> None:
    (root / "align.yaml").write_text(ALIGN_CONFIG)
    for run in ("a", "b"):
        d = root / run
        d.mkdir()
        (d / "resim.yaml").write_text(SCENARIO)
        drive = ["simulate", str(d / "resim.yaml"), "--out", str(d / "drive.mcap"), "--duration", "4.5", "-q"]
        assert main(drive) == 0  # the default start time: no --t0-ns
        config = str(root / "align.yaml")
        assert main(["align", str(d / "drive.mcap"), "--out", str(d / "ds"), "--config", config, "-q"]) == 0


def resimulated(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """``a/`` and ``b/``, each with ``resim.yaml``, ``drive.mcap`` and the dataset ``ds``."""
    return shared(tmp_path_factory, "resimulated", _build)
