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
                     "--config", str(trained["models_config"]), "--bootstrap", "30", "--json", "-q"])  # fmt: skip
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
    # the whole 95% interval above the majority-class rate (itself >= 1/4)
    assert real["accuracy"]["low"] > real["majority_rate"] >= real["chance_rate"] == 0.25
    assert real["recall_macro"]["low"] > 0.25


def test_evaluate_reports_every_table_key_and_figure(evaluated: tuple[dict[str, Any], Path]) -> None:
    results, out = evaluated
    assert list(results["models"]) == list(MODELS)
    roads = ["asphalt", "brick", "gravel", "muddy", "all"]
    assert results["roads"] == roads
    for name, m in results["models"].items():
        for road in roads:
            for metric in ("rmse", "fid", "freq_ssim"):
                e = m["table2"][road][metric]
                assert e["value"] is not None and e["low"] <= e["high"], (name, road, metric)
        assert 0 < m["table2"]["all"]["freq_ssim"]["value"] <= 1 and m["table2"]["all"]["rmse"]["value"] > 0
        for metric in ("accuracy", "precision", "recall", "f1", "precision_macro", "recall_macro", "f1_macro"):
            assert 0 <= m["table3"][metric]["value"] <= 1
        assert np.asarray(m["table3"]["confusion"]).sum() == results["n_windows"]
        samples = out / "samples" / name / "test"
        w = np.load(samples / "samples.npy")
        assert w.dtype == np.float32 and w.shape == (results["n_windows"], 3, 256)
    table2, table3 = (out / "table2.md").read_text(), (out / "table3.md").read_text()
    assert all(m in table2 and m in table3 for m in MODELS) and "freq ssim" in table2 and "real (reference)" in table3
    assert json.loads((out / "results.json").read_text())["models"].keys() == results["models"].keys()
    report = (out / "report.md").read_text()
    linked = [line.split("](")[1].rstrip(")") for line in report.splitlines() if line.startswith("![")]
    assert len(linked) == 6 and "## Table II" in report and "## Table III" in report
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
    assert "table3" not in again["models"]["test"]  # no train-split samples: no downstream row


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
