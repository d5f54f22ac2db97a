"""Alignment on simulated drives: accuracy against /sim/truth per speed, rejections, the dataset."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest

from sovkit.acquisition.reader import LogReader
from sovkit.alignment.dataset import PairedDataset, sha256_file
from sovkit.alignment.pipeline import align_log
from sovkit.alignment.streams import image_data
from sovkit.alignment.windows import WindowParams
from sovkit.sim.accuracy import evaluate
from tests.conftest import simulate_text, sov_cmd

pytestmark = pytest.mark.timeout(900)  # four simulated drives in the module fixture: minutes on a busy machine

CONSTANT = """
scenario: const-{v}
seed: {v}
route:
  - {{road: asphalt, length: 2000, lighting: day}}
speed:
  - {{phase: accelerate, to: {v}.0, accel: 6.0}}
  - {{phase: cruise, distance: 1500}}
camera: {{width: 64, height: 36, fps: 30}}
"""

EVENTFUL = """
scenario: eventful
seed: 3
route:
  - {road: asphalt, length: 130, lighting: day}
  - {road: gravel, length: 400, lighting: day}
speed:
  - {phase: accelerate, to: 8.0, accel: 2.0}
  - {phase: cruise, distance: 110}
  - {phase: brake, to: 0.0, decel: 3.0}
  - {phase: stop, duration: 3}
  - {phase: accelerate, to: 8.0, accel: 2.0}
  - {phase: cruise, distance: 250}
tires:
  - {wheel: fr, device: tire_fr, clock: {reset_at: 36.0, reset_gap: 0.3}}
gnss:
  quality:
    - {start: 28, end: 30, fix: rtk-float}
    - {start: 42, end: 43, fix: none}
camera: {width: 64, height: 36, fps: 30}
"""


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("sim")
    out = {f"v{v}": simulate_text(tmp, f"v{v}", CONSTANT.format(v=v), 150 / v + 12) for v in (5, 10, 20)}
    out["eventful"] = simulate_text(tmp, "eventful", EVENTFUL, 60)
    return out


@pytest.mark.parametrize("speed", [5, 10, 20])
def test_window_positions_within_centimetres_and_shapes_match_the_truth(drives: dict[str, Path], speed: int) -> None:
    r = evaluate(drives[f"v{speed}"], WindowParams(keyframe_every_m=2))
    assert r["windows"] > 60
    assert r["mean_speed_mps"] == pytest.approx(speed, rel=0.06)
    assert r["start_mae_m"] < 0.05 and r["end_mae_m"] < 0.05  # the target; measured: mm
    assert r["start_mae_m"] < 0.005 and r["end_mae_m"] < 0.012
    corr = r["corr_mean"]  # radial, tangential, lateral
    # fused (wheel + RTK) odometry, the default: measured 0.996-0.999 per axis at every speed (README);
    # RTK alone stays below 0.95 at 5 m/s (its integrated speed noise random-walks ~7 mm per window)
    assert min(corr) > 0.95
    assert r["odometry"] == {"fused": r["windows"]}


def test_rejections_have_their_reasons(drives: dict[str, Path]) -> None:
    pairs = align_log(drives["eventful"], WindowParams(keyframe_every_m=1.0, odometry="rtk"))
    rej = pairs.rejected
    for reason in ("not_forward", "fix_quality", "tactile_gap", "label_change", "past_end", "gnss_gap"):
        assert rej.get(reason, 0) > 0, (reason, rej)
    assert len(pairs.rows) > 100
    roads = {r["road_type"] for r in pairs.rows}
    assert roads == {"asphalt", "gravel"}
    assert all(r["fix_quality"] == 4 for r in pairs.rows)
    assert all(r["speed_mps"] >= 1.0 for r in pairs.rows)


def test_a_log_cut_mid_drive_still_aligns_up_to_the_cut(drives: dict[str, Path], tmp_path: Path) -> None:
    data = drives["eventful"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    # RTK odometry is causal; fused fits the circumference over ±100 m, so windows near a cut move by < 0.1 %
    full = align_log(drives["eventful"], WindowParams(odometry="rtk"))
    part = align_log(cut, WindowParams(odometry="rtk"))
    assert part.odometry["truncated"] == 1.0 and not part.error
    assert 0 < len(part.rows) < len(full.rows)
    # the pairs before the cut are the same pairs
    t_full = {r["t0_ns"]: i for i, r in enumerate(full.rows)}
    common = [(i, t_full[r["t0_ns"]]) for i, r in enumerate(part.rows) if r["t0_ns"] in t_full]
    assert len(common) >= len(part.rows) - 12  # keyframes near the cut may differ
    for i, j in common[:-12]:
        np.testing.assert_allclose(part.tactile[i], full.tactile[j], atol=1e-4)


def test_sov_align_builds_a_dataset_others_can_open(drives: dict[str, Path], tmp_path: Path) -> None:
    ds_dir = tmp_path / "ds"
    logs = [str(drives["v10"]), str(drives["eventful"])]
    proc = subprocess.run(
        sov_cmd("align", *logs, "--out", str(ds_dir), "--workers", "2"), capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == 0, proc.stderr
    table = pq.read_table(ds_dir / "index.parquet")
    tactile = np.load(ds_dir / "tactile.npy", mmap_mode="r")
    manifest = json.loads((ds_dir / "manifest.json").read_text())
    n = table.num_rows
    assert n > 100 and tactile.shape == (n, 3, 1024) and tactile.dtype == np.float32
    assert table.column("id").to_pylist() == list(range(n))
    assert {"source", "t0_ns", "s0_m", "speed_mps", "road_type", "lighting", "fix_quality", "image", "split"} <= set(
        table.column_names
    )
    assert set(table.column("split").to_pylist()) <= {"train", "val", "test"}
    for log in logs:
        src = manifest["sources"][sha256_file(log)]
        assert src["path"] == str(Path(log).resolve()) and src["name"] == Path(log).name and src["pairs"] > 0
    assert manifest["params"]["d_near"] == 0.6 and manifest["params"]["d_far"] == 20.0 and manifest["length"] == 1024
    # images are the camera's JPEG bytes, copied not re-encoded
    frames = {
        m.publish_time: image_data(m.data)
        for _, m in LogReader(drives["v10"]).messages(["/camera/front/image/compressed"])
    }
    all_rows = table.to_pylist()
    rows = [r for r in all_rows if r["source"] == drives["v10"].name]
    for r in rows[:: max(1, len(rows) // 10)]:
        assert (ds_dir / r["image"]).read_bytes() == frames[r["t0_ns"]]
    # the same log aligned alone gives the same windows (workers change nothing)
    alone = align_log(drives["v10"], WindowParams())
    np.testing.assert_array_equal(tactile[[r["id"] for r in rows]], alone.tactile)
    # incremental: nothing changed, nothing redone
    again = subprocess.run(sov_cmd("align", *logs, "--out", str(ds_dir)), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "0 new from 0 logs, 2 unchanged logs skipped" in again.stdout
    # other parameters: the logs are re-aligned, the dataset is replaced, not duplicated
    redo = subprocess.run(
        sov_cmd("align", logs[0], "--out", str(ds_dir), "--keyframe-every", "4"),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert redo.returncode == 0, redo.stderr
    assert pq.read_table(ds_dir / "index.parquet").num_rows < n

    stats = subprocess.run(
        sov_cmd("dataset", "stats", str(ds_dir), "--json"), capture_output=True, text=True, timeout=60
    )
    s = json.loads(stats.stdout)
    assert s["table"]["gravel"]["day"] > 0 and s["table"]["asphalt"]["day"] > 0
    assert sum(sum(v.values()) for v in s["table"].values()) == s["pairs"]
    assert s["rejected"]["label_change"] > 0
    text = subprocess.run(sov_cmd("dataset", "stats", str(ds_dir)), capture_output=True, text=True, timeout=60).stdout
    assert "road type" in text and "gravel" in text and "rejected keyframes" in text
    plot = subprocess.run(
        sov_cmd("dataset", "plot", str(ds_dir), "--out", str(tmp_path / "plots"), "--count", "4"),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert plot.returncode == 0, plot.stderr
    png = Path(plot.stdout.split()[0])
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000

    ds = PairedDataset(ds_dir)
    item = ds[0]
    assert item["image"][:2] == b"\xff\xd8" and item["tactile"].shape == (3, 1024)
    assert sum(len(PairedDataset(ds_dir, split)) for split in ("train", "val", "test")) == len(ds)


def test_split_by_segment_never_puts_one_window_in_two_splits(drives: dict[str, Path], tmp_path: Path) -> None:
    from sovkit.alignment.dataset import SplitParams, assign_splits

    pairs = align_log(drives["eventful"], WindowParams(keyframe_every_m=1.0))
    splits = assign_splits(pairs, SplitParams(by="segment", segment_m=50.0, val=0.3, test=0.3, seed=1), 19.4)
    assert {"train", "val", "test", "excluded"} >= set(splits) and len(set(splits) - {"excluded"}) >= 2
    for row, split in zip(pairs.rows, splits, strict=True):
        first, last = int(row["s0_m"] // 50), int((row["s0_m"] + 19.4) // 50)
        if first != last and split != "excluded":
            assert (
                split
                == assign_splits(pairs, SplitParams(by="segment", segment_m=50.0, val=0.3, test=0.3, seed=1), 0.0)[
                    pairs.rows.index(row)
                ]
            )


def test_bad_inputs_are_clear_errors(tmp_path: Path, drives: dict[str, Path]) -> None:
    proc = subprocess.run(
        sov_cmd("align", str(tmp_path / "nope.mcap"), "--out", str(tmp_path / "ds")),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1 and "no such log" in proc.stderr
    cfg = tmp_path / "align.yaml"
    cfg.write_text("window: {d_near: 30, d_far: 20}\n")
    proc = subprocess.run(
        sov_cmd("align", str(drives["v10"]), "--out", str(tmp_path / "ds"), "--config", str(cfg)),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 1 and "need 0 <= d_near < d_far" in proc.stderr
    not_ds = tmp_path / "junk"
    not_ds.mkdir()
    (not_ds / "notes.txt").write_text("mine")
    proc = subprocess.run(
        sov_cmd("align", str(drives["v10"]), "--out", str(not_ds)), capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 1 and "not a dataset" in proc.stderr and (not_ds / "notes.txt").read_text() == "mine"


def test_torch_dataset_reads_the_pairs(drives: dict[str, Path], tmp_path: Path) -> None:
    torch = pytest.importorskip("torch", reason="torch is the optional 'train' extra")
    from sovkit.alignment.dataset import SplitParams
    from sovkit.alignment.runner import align_logs
    from sovkit.vtsyn.training.data import TorchPairedDataset

    align_logs([drives["v20"]], tmp_path / "ds", WindowParams(), SplitParams(val=0, test=0))
    ds: Any = TorchPairedDataset(tmp_path / "ds", split="train", image_size=(32, 64))
    image, tactile, _ = ds[0]
    assert image.shape == (3, 32, 64) and tactile.shape == (3, 1024) and isinstance(tactile, torch.Tensor)


def test_a_labels_file_replaces_the_logs_labels(drives: dict[str, Path], tmp_path: Path) -> None:
    from sovkit.alignment.labels import load_labels

    yml = tmp_path / "labels.yaml"
    yml.write_text("- {start_s: 0, road_type: dirt, lighting: night}\n")
    pairs = align_log(drives["eventful"], WindowParams(keyframe_every_m=1.0), load_labels(yml))
    assert {(r["road_type"], r["lighting"]) for r in pairs.rows} == {("dirt", "night")}
    assert pairs.rejected.get("label_change", 0) == 0  # the file has no change, so none is rejected
    csv_file = tmp_path / "labels.csv"
    name = drives["eventful"].name
    csv_file.write_text(
        f"log,start_s,road_type,lighting\n{name},0,brick,day\n{name},10,cement,day\nother.mcap,0,mud,night\n"
    )
    pairs = align_log(drives["eventful"], WindowParams(keyframe_every_m=1.0), load_labels(csv_file))
    roads = [r["road_type"] for r in pairs.rows]
    assert set(roads) == {"brick", "cement"} and roads.index("cement") > 0
    assert pairs.rejected["label_change"] > 0
    bad = tmp_path / "bad.csv"
    bad.write_text("log,start,road_type\n,0,asphalt\n")
    with pytest.raises(Exception, match="unknown column 'start'"):
        load_labels(bad)
    bad.write_text("start_s,road_type\nsoon,asphalt\n")
    with pytest.raises(Exception, match="start_s must be a number"):
        load_labels(bad)
