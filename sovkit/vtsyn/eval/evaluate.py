"""``evaluate_runs``: every model scored by the same code on the same dataset split (Tables II-III).

For each RUN: its samples for the evaluation split (Table II against the real windows of the
same images) and for the train split (a road-type CNN trained on them, tested on the real
evaluation windows: Table III). FID uses the penultimate features of a CNN trained on real
train windows (``classifier``, else trained here).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.alignment.dataset import PairedDataset
from sovkit.errors import ConfigError
from sovkit.vtsyn.errors import EvaluationError
from sovkit.vtsyn.eval.compute import ALL, table_three, table_two
from sovkit.vtsyn.eval.samples_io import Samples, read_samples, run_kind, synthesize


def _real(dataset: Path, split: str) -> Samples:
    ds = PairedDataset(dataset, split)
    if not len(ds):
        raise EvaluationError(f"{dataset}: no pairs in split {split!r}")
    return Samples(
        np.asarray(ds.tactile[np.asarray(ds.indices, np.int64)], np.float32), [ds.rows[j] for j in ds.indices]
    )


def _join(real: Samples, syn: Samples, name: str) -> Samples:
    """Synthetic windows in the order of the real rows (by dataset id)."""
    pos = {r["id"]: i for i, r in enumerate(syn.rows)}
    missing = [r["id"] for r in real.rows if r["id"] not in pos]
    if missing:
        raise EvaluationError(f"{name}: no synthetic window for {len(missing)} pairs (e.g. id {missing[0]})")
    idx = [pos[r["id"]] for r in real.rows]
    return Samples(syn.windows[idx], [syn.rows[i] for i in idx])


def _name(run: Path, kind: str, taken: set[str]) -> str:
    base = kind if kind != "samples" else run.name
    name, k = base, 2
    while name in taken:
        name, k = f"{base}-{k}", k + 1
    taken.add(name)
    return name


def evaluate_runs(runs: Sequence[str | Path], dataset: str | Path, *, split: str = "test",
                  out: str | Path | None = None,
                  classifier: str | Path | None = None, config: str = "tiny", resamples: int = 200, seed: int = 0,
                  device: str = "cpu", figures: bool = True, quiet: bool = False) -> dict[str, Any]:  # fmt: skip
    """Score every run; write results.json, tables and (with ``figures``) PNGs + report.md into ``out``."""
    from sovkit.vtsyn.baselines.config import load_models_config
    from sovkit.vtsyn.eval.classifier import apply
    from sovkit.vtsyn.eval.downstream import load_classifier, train_on
    from sovkit.vtsyn.sampling.samples import write_samples

    t0 = time.perf_counter()
    kinds = [(Path(r), run_kind(Path(r))) for r in runs]  # every RUN checked before anything trains
    root = Path(dataset)
    outdir = Path(out) if out is not None else None
    cfg, _ = load_models_config(config)
    real, train_split = _real(root, split), cfg.data.train_split
    roads = [str(r.get("road_type") or "unknown") for r in real.rows]
    if classifier is not None:
        clf, classes = load_classifier(Path(classifier))
    else:
        if outdir is None:
            raise ConfigError("give --classifier CLF or --out DIR (where the real-window classifier is trained)")
        real_train = _real(root, train_split)
        clf, classes = train_on(real_train, cfg, root, out=outdir / "classifiers" / "real", source="real", quiet=quiet)
    cls_index = {c: i for i, c in enumerate(classes)}
    known = np.asarray([r in cls_index for r in roads])
    y_true = np.asarray([cls_index.get(r, -1) for r in roads], np.int64)
    pred_real, feat_real = apply(clf, real.windows)
    results: dict[str, Any] = {
        "dataset": str(root.resolve()), "split": split, "n_windows": len(real.rows), "classes": classes,
        "roads": [*sorted(set(roads)), ALL], "resamples": resamples, "models": {},
        "real_classifier": table_three(y_true[known], pred_real[known], classes, resamples=resamples, seed=seed),
    }  # fmt: skip
    taken: set[str] = set()
    windows_by_model: dict[str, np.ndarray] = {}
    for run, kind in kinds:
        name = _name(run, kind, taken)
        if kind == "samples":
            every = read_samples(run)
            test, train = _join(real, every.split(split), name), every.split(train_split)
        else:
            test = _join(real, synthesize(run, root, split, seed=seed, device=device), name)
            train = synthesize(run, root, train_split, seed=seed + 1, device=device)
            if outdir is not None:
                meta = test.rows[0] if test.rows else {}
                for part, s in ((split, test), (train_split, train)):
                    where = outdir / "samples" / name / part
                    write_samples(where, s.windows, s.rows, model=str(meta.get("model", kind)),
                                  sampler=str(meta.get("sampler", "")), steps=int(meta.get("steps") or 0),
                                  guidance=float(meta.get("guidance") or 1.0))  # fmt: skip
        _, feat_syn = apply(clf, test.windows)
        entry: dict[str, Any] = {
            "run": str(run),
            "kind": kind,
            "model": test.rows[0].get("model") if test.rows else kind,
        }
        entry["table2"] = table_two(
            real.windows, test.windows, feat_real, feat_syn, roads, resamples=resamples, seed=seed
        )
        if len(train.rows):
            clf_dir = outdir / "classifiers" / name if outdir else None
            own, _ = train_on(train, cfg, root, out=clf_dir, source=name, quiet=quiet, classes=classes)
            pred, _ = apply(own, real.windows)
            entry["table3"] = table_three(y_true[known], pred[known], classes, resamples=resamples, seed=seed)
        results["models"][name] = entry
        windows_by_model[name] = test.windows
    results["seconds"] = round(time.perf_counter() - t0, 2)
    if outdir is not None:
        from sovkit.vtsyn.eval.report import write_outputs

        write_outputs(outdir, results, real.windows, roads, windows_by_model, figures=figures)
    return results


def load_results(path: str | Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(Path(path).read_text())
    return data
