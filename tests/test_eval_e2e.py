"""End to end: vtSyn, CGAN, CVAE, DiffWave and the classifier train at tiny size; `sov evaluate` scores them."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sovkit.tools.cli import main
from tests.eval_data import make_eval_dataset, shortened

pytestmark = pytest.mark.timeout(900)  # every model trained at tiny in the module fixture: minutes on a busy machine

MODELS = ("vtsyn", "cgan", "cvae", "diffwave")


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    import torch

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("eval")
    ds = make_eval_dataset(root)
    vt_cfg = shortened(Path(str(resources.files("sovkit.vtsyn") / "configs" / "tiny.yaml")), root / "vtsyn.yaml",
                       {"vae": 3, "condition": 1, "diffusion": 8}, {"sample": {"steps": 10}}, threads=1)  # fmt: skip
    m_tiny = Path(str(resources.files("sovkit.vtsyn.baselines") / "configs" / "tiny.yaml"))
    m_cfg = shortened(m_tiny, root / "models.yaml", {"cgan": 6, "cvae": 6, "diffwave": 6}, {"diffwave": {"steps": 20}})
    paths = {"ds": ds, "models_config": m_cfg}
    assert main(["train", "all", str(ds), "--config", str(vt_cfg), "--out", str(root / "vtsyn"), "-q"]) == 0
    assert main(["train", "classifier", str(ds), "--config", str(m_cfg), "--out", str(root / "clf"), "-q"]) == 0
    for kind in MODELS[1:]:
        args = ["train", kind, str(ds), "--config", str(m_cfg), "--out", str(root / kind), "-q"]
        assert main([*args, "--condition-from", str(root / "vtsyn")]) == 0
    paths.update({name: root / name for name in (*MODELS, "clf")})
    return paths


@pytest.fixture(scope="module")
def evaluated(trained: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    import contextlib
    import io

    out = tmp_path_factory.mktemp("evaluation") / "ev"
    runs = [str(trained[m]) for m in MODELS]
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = main(["evaluate", *runs, str(trained["ds"]), "--classifier", str(trained["clf"]), "--out", str(out),
                     "--config", str(trained["models_config"]), "--bootstrap", "30", "--block-m", "10", "--json",
                     "-q"])  # fmt: skip
    assert code == 0
    return json.loads(buf.getvalue()), out


def test_baseline_runs_have_the_run_layout(trained: dict[str, Path]) -> None:
    for kind in (*MODELS[1:], "clf"):
        run = trained[kind]
        info = json.loads((run / "run.json").read_text())
        stage = "classifier" if kind == "clf" else kind
        assert info["model"] == stage and info["stages"][stage]["finished"]
        assert (run / "config.yaml").exists() and (run / f"loss_{stage}.png").exists()
        assert (run / "checkpoints" / f"{stage}.pt").exists() and (run / "losses.jsonl").exists()
    assert "from" in json.loads((trained["cgan"] / "run.json").read_text())["condition_weights"]


def test_classifier_on_real_windows_beats_chance(evaluated: tuple[dict[str, Any], Path]) -> None:
    real = evaluated[0]["real_classifier"]
    assert len(evaluated[0]["classes"]) == 4
    # above the majority-class rate (itself >= 1/4), the whole 95% interval (10 m stretches resampled) above chance
    assert real["accuracy"]["value"] > real["majority_rate"] >= real["chance_rate"] == 0.25
    assert real["accuracy"]["low"] > real["chance_rate"], real["accuracy"]
    assert real["recall_macro"]["low"] > 0.25


SIMPLE = ("class-mean", "nearest-neighbour", "vtsyn-shuffled")


def test_evaluate_reports_every_table_key_and_figure(evaluated: tuple[dict[str, Any], Path]) -> None:
    results, out = evaluated
    assert list(results["models"]) == [*MODELS, *SIMPLE] and results["simple"] == list(SIMPLE)
    assert set(results["protocol"]) == {"table3", "table3_tstr"} and "trained on real" in results["protocol"]["table3"]
    assert results["intervals"]["unit"] == "10 m stretches of road" and results["intervals"]["units"] >= 8
    roads = ["asphalt", "brick", "gravel", "muddy", "all"]
    assert results["roads"] == roads
    for name, m in results["models"].items():
        for road in roads:
            for metric in ("rmse", "rmse_norm", "fid", "freq_ssim"):
                e = m["table2"][road][metric]
                assert e["value"] is not None and e["low"] <= e["high"], (name, road, metric)
        assert 0 < m["table2"]["all"]["freq_ssim"]["value"] <= 1 and m["table2"]["all"]["rmse"]["value"] > 0
        for metric in ("accuracy", "precision", "recall", "f1", "precision_macro", "recall_macro", "f1_macro"):
            assert 0 <= m["table3"][metric]["value"] <= 1 and 0 <= m["table3_tstr"][metric]["value"] <= 1
        assert np.asarray(m["table3"]["confusion"]).sum() == results["n_windows"]
        assert np.asarray(m["table3_tstr"]["confusion"]).sum() == results["n_windows"]
        samples = out / "samples" / name / "test"
        w = np.load(samples / "samples.npy")
        assert w.dtype == np.float32 and w.shape == (results["n_windows"], 3, 256)
    table2, table3 = (out / "table2.md").read_text(), (out / "table3.md").read_text()
    tstr = (out / "table3_tstr.md").read_text()
    assert all(m in table2 and m in table3 and m in tstr for m in (*MODELS, *SIMPLE)) and "freq ssim" in table2
    assert "real (ceiling)" in table3 and "real (reference)" in tstr and "RMSE (normalised)" in table2
    assert json.loads((out / "results.json").read_text())["models"].keys() == results["models"].keys()
    report = (out / "report.md").read_text()
    linked = [line.split("](")[1].rstrip(")") for line in report.splitlines() if line.startswith("![")]
    assert len(linked) == 6 and "## Table II" in report and "## Table III: the paper's protocol" in report
    assert "train on synthetic, test on real" in report
    for name in linked:
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", name


def test_a_samples_folder_scores_like_its_run(trained: dict[str, Path], evaluated: tuple[dict[str, Any], Path]) -> None:
    import pyarrow.parquet as pq

    from sovkit.vtsyn.eval import evaluate_runs

    results, out = evaluated
    folder = out / "samples" / "cvae" / "test"
    cols = pq.read_table(folder / "samples.parquet").column_names
    assert {"id", "road_type", "lighting", "split", "model", "sampler", "steps"} <= set(cols)
    again = evaluate_runs([folder], trained["ds"], classifier=trained["clf"], resamples=0,
                          config=str(trained["models_config"]))  # fmt: skip
    mine, theirs = again["models"]["test"]["table2"]["all"], results["models"]["cvae"]["table2"]["all"]
    assert mine["rmse"]["value"] == pytest.approx(theirs["rmse"]["value"])
    assert mine["fid"]["value"] == pytest.approx(theirs["fid"]["value"], rel=1e-4)
    assert "table3_tstr" not in again["models"]["test"]  # no train-split samples: no train-on-synthetic row
    assert again["models"]["test"]["table3"]["accuracy"]["value"] == pytest.approx(
        results["models"]["cvae"]["table3"]["accuracy"]["value"]
    )  # the paper's protocol needs test windows only


def test_table3_follows_the_papers_protocol(trained: dict[str, Path], tmp_path: Path) -> None:
    """The real-trained CNN classifies the synthetic windows: give it the real windows of other roads."""
    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.eval import evaluate_runs
    from sovkit.vtsyn.eval.classifier import apply
    from sovkit.vtsyn.eval.downstream import load_classifier
    from sovkit.vtsyn.sampling.samples import write_samples

    ds = PairedDataset(trained["ds"], "test")
    rows = [ds.rows[j] for j in ds.indices]
    real = np.asarray(ds.tactile[np.asarray(ds.indices)], np.float32)
    roads = np.asarray([r["road_type"] for r in rows])
    clf, classes = load_classifier(trained["clf"])
    truth = np.asarray([classes.index(r) for r in roads.tolist()])
    pred = apply(clf, real)[0]
    # each test window replaced by a real test window the real-trained CNN assigns to another road type
    swapped = np.stack([real[np.flatnonzero(pred != t)[i % int((pred != t).sum())]] for i, t in enumerate(truth)])
    train = PairedDataset(trained["ds"], "train")
    folder = tmp_path / "swapped"
    write_samples(folder, np.concatenate([swapped, np.asarray(train.tactile[np.asarray(train.indices)])]),
                  [*rows, *(train.rows[j] for j in train.indices)], model="swapped", sampler="-", steps=0,
                  guidance=1.0)  # fmt: skip
    got = evaluate_runs([folder], trained["ds"], classifier=trained["clf"], resamples=0, simple=False,
                        config=str(trained["models_config"]), quiet=True)  # fmt: skip
    m = got["models"]["swapped"]
    assert m["table3"]["accuracy"]["value"] == 0.0  # every synthetic window classified as another road
    assert m["table3"]["confusion"] == _confusion(truth, apply(clf, swapped)[0], len(classes))
    # train on synthetic (here: the real train windows), test on real: the other protocol does not see the swap
    assert m["table3_tstr"]["accuracy"]["value"] > 0.25 == got["real_classifier"]["chance_rate"]


def _confusion(y: np.ndarray, p: np.ndarray, n: int) -> list[list[int]]:
    m = np.zeros((n, n), np.int64)
    np.add.at(m, (y, p), 1)
    return m.tolist()


def test_vtsyn_image_features_are_computed_once_per_split(
    trained: dict[str, Path], evaluated: tuple[dict[str, Any], Path]
) -> None:
    """Its synthesis, the nearest-neighbour baseline and the shuffled control share one pass per split."""
    import torch

    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.sampling.synthesizer import Synthesizer

    assert evaluated[0]["feature_cache"] == {"runs": 1, "computed": 2, "reused": 4}
    ds = PairedDataset(trained["ds"], "test")
    paths = [trained["ds"] / str(ds.rows[j]["image"]) for j in ds.indices[:40]]
    syn = Synthesizer.from_run(trained["vtsyn"])
    parallel, serial = syn.features(paths, batch=32, workers=1), syn.features(paths, batch=32, workers=0)
    assert parallel.shape == (40, syn.cfg.condition.dim) and torch.equal(parallel, serial)  # 2 batches, 1 worker


def test_evaluate_overrides_the_sampler_and_reports_normalised_rmse(trained: dict[str, Path]) -> None:
    from sovkit.vtsyn.eval import evaluate_runs

    got = evaluate_runs([trained["vtsyn"]], trained["ds"], classifier=trained["clf"], resamples=0, simple=False,
                        config=str(trained["models_config"]), sampler="ddim", steps=3, eta=0.0, quiet=True)  # fmt: skip
    m = got["models"]["vtsyn"]
    assert (m["sampler"], m["steps"], m["eta"]) == ("ddim", 3, 0.0)
    t2, scale = m["table2"]["all"], np.asarray(got["rmse_norm_scale"])
    assert scale.shape == (3,) and (scale > 0).all()
    assert t2["rmse_norm"]["value"] < t2["rmse"]["value"]  # m/s² divided by scales of tens of m/s²


@pytest.mark.parametrize(
    ("args", "message"),
    [(["evaluate", "only-one-path"], "at least one RUN"), (["evaluate", "/nonexistent/run", "DS"], "neither a run")],
)
def test_evaluate_errors_are_one_line(trained: dict[str, Path], args: list[str], message: str,
                                      capsys: pytest.CaptureFixture[str]) -> None:  # fmt: skip
    args = [str(trained["ds"]) if a == "DS" else a for a in args]
    assert main(args) == 1
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
