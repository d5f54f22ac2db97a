"""vtSyn carries the road (issue 28): one speed, three roads, so only the road can tell windows apart.

Controls, not tuned constants: a band-power road classifier fitted on real train windows
must label the synthetic test windows far above chance and far above the same model given
shuffled conditions (same noise), and the per-road band-power order of the synthetic windows
must be the real one. The figures of the paper's single-signal model are in docs/vtsyn.md.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from sovkit.alignment.dataset import PairedDataset
from sovkit.vtsyn.eval.bands import BandClassifier, band_power
from sovkit.vtsyn.sampling.synthesizer import Synthesizer
from sovkit.vtsyn.training.transform import speeds_of
from tests.conftest import sov_cmd
from tests.eval_data import resplit
from tests.vtsyn_data import _run

torch.set_num_threads(1)
pytestmark = pytest.mark.timeout(900)
ROADS = ("asphalt", "dirt", "muddy")
BAND = (25, 60)  # rfft bins of the 256-point window, 1.3-3.1 cycles/m: radial power there ranks the real roads
SCENARIO = """
scenario: vtsyn-road
seed: 5
route:
  - {road: asphalt, length: 130, lighting: day}
  - {road: dirt, length: 130, lighting: day}
  - {road: muddy, length: 130, lighting: day}
speed:
  - {phase: stop, duration: 1}
  - {phase: accelerate, to: 8.0, accel: 4.0}
  - {phase: cruise, distance: 390}
  - {phase: stop, duration: 1}
camera: {width: 160, height: 90, fps: 30}
"""


@pytest.fixture(scope="session")
def road_drive(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.getbasetemp() / "vtsyn-road"
    out = root / "ds"
    if not (out / "manifest.json").exists():
        root.mkdir(parents=True, exist_ok=True)
        (root / "sc.yaml").write_text(SCENARIO)
        _run(["simulate", str(root / "sc.yaml"), "--out", str(root / "d.mcap"), "-q"])
        _run(["align", str(root / "d.mcap"), "--out", str(out), "--length", "256", "--keyframe-every", "1",
              "--channels", "both", "-q"])  # fmt: skip
        resplit(out, train=0.6)
    return out


def road_figures(run: Path, ds: Path) -> dict[str, Any]:
    """Classifier accuracy (real, conditional, shuffled) and per-road band power of the test windows."""
    syn = Synthesizer.from_run(run)
    tr, te = PairedDataset(ds, "train"), PairedDataset(ds, "test")
    rows, trows = [te.rows[j] for j in te.indices], [tr.rows[j] for j in tr.indices]
    clf = BandClassifier(np.asarray(tr.tactile[tr.indices]), [r["road_type"] for r in trows])
    real, roads = np.asarray(te.tactile[te.indices]), [r["road_type"] for r in rows]
    feats = syn.features([ds / r["image"] for r in rows])
    speed = torch.from_numpy(speeds_of(rows))
    perm = torch.randperm(len(rows), generator=torch.Generator().manual_seed(0))
    views = {"real": real, "cond": syn.generate(feats, speed, seed=1),
             "shuffled": syn.generate(feats[perm], speed[perm], seed=1)}  # fmt: skip
    y = np.asarray(roads)
    out: dict[str, Any] = {"chance": 1 / len(set(roads))}
    for name, w in views.items():
        bp = band_power(w, *BAND)[:, 0]  # radial, between the wheel harmonics' floor and the 256-point Nyquist
        out[name] = {"accuracy": clf.accuracy(w, roads)["all"], "power": [float(bp[y == r].mean()) for r in ROADS]}
    return out


@pytest.fixture(scope="session")
def road_run(road_drive: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`sov train all --config tiny` on the road drive."""
    run = tmp_path_factory.getbasetemp() / "vtsyn-road-run"
    if not (run / "checkpoints" / "diffusion.pt").exists():
        proc = subprocess.run(
            sov_cmd("train", "all", str(road_drive), "--config", "tiny", "--out", str(run), "-q"),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr
    return run


def test_synthetic_windows_carry_the_road(road_drive: Path, road_run: Path) -> None:
    f = road_figures(road_run, road_drive)
    print("road figures", f)
    assert f["real"]["accuracy"] > 0.8  # the data do carry the road at one speed
    assert np.argsort(f["real"]["power"]).tolist() == [0, 1, 2]  # asphalt < dirt < muddy
    # shuffled conditions stay near chance (a few windows' binomial noise); the true condition far above both
    control = max(f["chance"], f["shuffled"]["accuracy"])
    assert f["cond"]["accuracy"] > control + 0.3, f
    assert np.argsort(f["cond"]["power"]).tolist() == [0, 1, 2], f


def test_online_predictions_follow_the_road(
    road_drive: Path, road_run: Path, tmp_path_factory: pytest.TempPathFactory
) -> None:
    """`sov predict` (the live model of `sov record --predict`) over the same drive: the per-road band power
    of its predicted windows has the real order, and a real-trained classifier labels them far above chance
    (measured: radial power 8.1k / 10.6k / 28.4k, accuracy 0.88; the drive includes the training stretch)."""
    from sovkit.acquisition.reader import LogReader
    from sovkit.schemas.registry import decoder

    out = tmp_path_factory.mktemp("road-predict") / "predicted.mcap"
    _run(["predict", str(road_drive.parent / "d.mcap"), "--run", str(road_run), "--out", str(out), "--every-m", "6",
          "--steps", "10", "-q"])  # fmt: skip
    pred, score = decoder("sov_msgs/msg/TactilePrediction"), decoder("sov_msgs/msg/PredictionScore")
    windows: dict[int, np.ndarray] = {}
    roads: dict[int, str] = {}
    for ch, m in LogReader(out).messages():
        if ch.topic == "/vtsyn/predicted":
            p = pred(m.data)
            windows[p.header.stamp.sec * 10**9 + p.header.stamp.nanosec] = np.asarray(p.window, np.float32)
        elif ch.topic == "/vtsyn/score":
            s = score(m.data)
            roads[s.header.stamp.sec * 10**9 + s.header.stamp.nanosec] = str(s.road_type)
    keys = [t for t in windows if roads.get(t) in ROADS]  # scored: the wheel crossed one road's stretch
    w = np.stack([windows[t].reshape(3, -1) for t in keys])
    y = np.asarray([roads[t] for t in keys])
    assert all((y == r).sum() >= 10 for r in ROADS), {r: int((y == r).sum()) for r in ROADS}
    bp = band_power(w, *BAND)[:, 0]
    power = [float(np.median(bp[y == r])) for r in ROADS]
    tr = PairedDataset(road_drive, "train")
    clf = BandClassifier(np.asarray(tr.tactile[tr.indices]), [tr.rows[j]["road_type"] for j in tr.indices])
    accuracy = clf.accuracy(w, list(y))["all"]
    print("online road figures", power, accuracy)
    assert np.argsort(power).tolist() == [0, 1, 2], power
    assert accuracy > 1 / len(ROADS) + 0.3, accuracy
