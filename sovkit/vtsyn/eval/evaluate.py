"""``evaluate_runs``: every model scored by the same code on the same dataset split (Tables II-III).

For each RUN: its samples for the evaluation split and for the train split.

- Table II: the evaluation-split samples against the real windows of the same images.
- Table III, the paper's protocol (section IV): "we initially trained a CNN-based
  classification algorithm based on real tactile data. Subsequently, the tactile data
  synthesized by various algorithms were evaluated": the road-type CNN trained on the real
  train windows classifies each model's synthetic evaluation windows against their images'
  road types; its row ``real`` (the same CNN on the real evaluation windows) is the ceiling.
- ``table3_tstr``, the other protocol (train on synthetic, test on real): a CNN trained on
  each model's synthetic train windows classifies the real evaluation windows.

FID uses the penultimate features of the CNN trained on real train windows. Every interval
resamples the split's units (:func:`resampling_units`), not windows: overlapping windows of
one stretch of road are not independent. The simple baselines (:mod:`sovkit.vtsyn.eval.simple`)
are scored like the models.
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.dataset import PairedDataset
from sovkit.errors import ConfigError
from sovkit.vtsyn.errors import EvaluationError
from sovkit.vtsyn.eval.compute import ALL, table_three, table_two
from sovkit.vtsyn.eval.samples_io import Samples, read_samples, run_kind, synthesize

if TYPE_CHECKING:
    from sovkit.vtsyn.sampling.cache import SynthCache

PROTOCOLS = {
    "table3": "the paper's: a road-type CNN trained on real train windows classifies each model's synthetic "
    "windows of the evaluation split (row real: the same CNN on the real windows, the ceiling)",
    "table3_tstr": "train on synthetic, test on real: a CNN trained on each model's synthetic train windows "
    "classifies the real windows of the evaluation split",
}


@dataclass(frozen=True)
class Sampling:
    """``sov evaluate --sampler/--steps/--eta``: overrides of a vtSyn run's ``sample`` section (None: the run's)."""

    sampler: str | None = None
    steps: int | None = None
    eta: float | None = None

    def synthesize(self, run: Path, dataset: Path, split: str, *, seed: int, device: str,
                   shuffle: npt.NDArray[np.int64] | None = None,
                   cache: SynthCache | None = None) -> Samples:  # fmt: skip
        return synthesize(run, dataset, split, seed=seed, device=device, sampler=self.sampler, steps=self.steps,
                          eta=self.eta, shuffle=shuffle, cache=cache)  # fmt: skip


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


def resampling_units(rows: Sequence[dict[str, Any]], manifest: dict[str, Any], block_m: float | None = None
                     ) -> tuple[npt.NDArray[np.int64], str]:  # fmt: skip
    """The unit every interval resamples, per row, and its description.

    The dataset's split unit: the road segment (``split: {by: segment}``: the log and its
    ``segment_m`` segment) or the drive (``by: drive``). With ``block_m``: stretches of that many
    metres of each drive instead (for a split with too few drives to resample).
    """
    from sovkit.vtsyn.eval.bootstrap import units_of

    split = manifest.get("split") or {}
    if block_m is not None:
        if block_m <= 0:
            raise ConfigError(f"--block-m {block_m}: need a positive length")
        return units_of(rows, segment_m=block_m), f"{block_m:g} m stretches of road"
    what = f"road segments ({split.get('segment_m', '?')} m)" if split.get("by") == "segment" else "drives"
    return units_of(rows), what


def normalised_scale(train: Samples, percentile: float) -> npt.NDArray[np.float32]:
    """The paper's units: per channel, the ``percentile`` of |a| of the real train windows [3] (m/s² per unit)."""
    from sovkit.vtsyn.training.transform import percentile_scale

    return percentile_scale(train.windows, percentile)


def evaluate_runs(runs: Sequence[str | Path], dataset: str | Path, *, split: str = "test",
                  out: str | Path | None = None, classifier: str | Path | None = None, config: str = "tiny",
                  resamples: int = 200, seed: int = 0, device: str = "cpu", figures: bool = True,
                  quiet: bool = False, sampler: str | None = None, steps: int | None = None,
                  eta: float | None = None, simple: bool = True,
                  block_m: float | None = None) -> dict[str, Any]:  # fmt: skip
    """Score every run (and with ``simple`` the simple baselines); with ``out`` write results.json, tables,
    figures and report.md there. ``sampler``/``steps``/``eta`` override the vtSyn runs' samplers."""
    from sovkit.vtsyn.baselines.config import load_models_config
    from sovkit.vtsyn.eval.classifier import apply
    from sovkit.vtsyn.eval.downstream import load_classifier, train_on
    from sovkit.vtsyn.sampling.cache import SynthCache
    from sovkit.vtsyn.sampling.samples import write_samples

    t0 = time.perf_counter()
    kinds = [(Path(r), run_kind(Path(r))) for r in runs]  # every RUN checked before anything trains
    if sampler not in (None, "ddpm", "ddim"):
        raise ConfigError(f"--sampler {sampler}: allowed ddpm, ddim")
    root = Path(dataset)
    outdir = Path(out) if out is not None else None
    cfg, _ = load_models_config(config)
    train_split = cfg.data.train_split
    real, real_train = _real(root, split), _real(root, train_split)
    manifest = PairedDataset(root).manifest
    units, unit_name = resampling_units(real.rows, manifest, block_m)
    roads = [str(r.get("road_type") or "unknown") for r in real.rows]
    if classifier is not None:
        clf, classes = load_classifier(Path(classifier), device)
    else:
        if outdir is None:
            raise ConfigError("give --classifier CLF or --out DIR (where the real-window classifier is trained)")
        clf, classes = train_on(real_train, cfg, root, out=outdir / "classifiers" / "real", source="real", quiet=quiet)
    cls_index = {c: i for i, c in enumerate(classes)}
    known = np.asarray([r in cls_index for r in roads])
    y_true = np.asarray([cls_index.get(r, -1) for r in roads], np.int64)
    kw = {"resamples": resamples, "seed": seed}
    scale = normalised_scale(real_train, cfg.data.scale_percentile)

    def three(pred: npt.NDArray[np.int64]) -> dict[str, Any]:
        return table_three(y_true[known], pred[known], classes, units=units[known], **kw)

    pred_real, feat_real = apply(clf, real.windows)
    results: dict[str, Any] = {
        "dataset": str(root.resolve()), "split": split, "n_windows": len(real.rows), "classes": classes,
        "roads": [*sorted(set(roads)), ALL], "resamples": resamples,
        "intervals": {"unit": unit_name, "units": len(np.unique(units)), "level": 0.95},
        "protocol": PROTOCOLS, "rmse_norm_scale": [float(s) for s in scale], "models": {}, "simple": [],
        "real_classifier": three(pred_real),
    }  # fmt: skip
    windows_by_model: dict[str, npt.NDArray[np.float32]] = {}

    def score(name: str, entry: dict[str, Any], test: Samples, train: Samples) -> None:
        pred_syn, feat_syn = apply(clf, test.windows)
        entry["table2"] = table_two(real.windows, test.windows, feat_real, feat_syn, roads, units=units, scale=scale,
                                    **kw)  # fmt: skip
        entry["table3"] = three(pred_syn)
        if len(train.rows):
            clf_dir = outdir / "classifiers" / name if outdir else None
            own, _ = train_on(train, cfg, root, out=clf_dir, source=name, quiet=quiet, classes=classes)
            entry["table3_tstr"] = three(apply(own, real.windows)[0])
        results["models"][name] = entry
        windows_by_model[name] = test.windows

    def save(name: str, kind: str, test: Samples, train: Samples) -> None:
        if outdir is None:
            return
        meta = test.rows[0] if test.rows else {}
        for part, s in ((split, test), (train_split, train)):
            write_samples(outdir / "samples" / name / part, s.windows, s.rows, model=str(meta.get("model", kind)),
                          sampler=str(meta.get("sampler", "")), steps=int(meta.get("steps") or 0),
                          guidance=float(meta.get("guidance") or 1.0))  # fmt: skip

    taken: set[str] = set()
    vtsyn_runs: list[Path] = []
    over = Sampling(sampler, steps, eta)
    cache = SynthCache(device)  # each vtSyn run loaded, and its image features computed, once
    for run, kind in kinds:
        name = _name(run, kind, taken)
        if kind == "samples":
            every = read_samples(run)
            test, train = _join(real, every.split(split), name), every.split(train_split)
        else:
            vt = over if kind == "vtsyn" else Sampling()
            test = _join(real, vt.synthesize(run, root, split, seed=seed, device=device, cache=cache), name)
            train = vt.synthesize(run, root, train_split, seed=seed + 1, device=device, cache=cache)
            save(name, kind, test, train)
            if kind == "vtsyn":
                vtsyn_runs.append(run)
        meta = test.rows[0] if test.rows else {}
        entry: dict[str, Any] = {"run": str(run), "kind": kind, "model": meta.get("model", kind),
                 **{k: meta[k] for k in ("sampler", "steps", "eta") if k in meta}}  # fmt: skip
        score(name, entry, test, train)
    if simple:
        params = manifest.get("params") or {}
        window_m = float(params.get("d_far", 20.0)) - float(params.get("d_near", 0.6))
        where = (root, split, train_split)
        for base, test, train, source in _simple(real, real_train, window_m, vtsyn_runs, where, seed, over, cache):
            name = _name(Path(base), base, taken)
            save(name, base, test, train)
            score(name, {"run": source, "kind": "simple", "model": base}, test, train)
            results["simple"].append(name)
    results["feature_cache"] = cache.stats()
    results["seconds"] = round(time.perf_counter() - t0, 2)
    if outdir is not None:
        from sovkit.vtsyn.eval.report import write_outputs

        write_outputs(outdir, results, real.windows, roads, windows_by_model, figures=figures)
    return results


def _simple(real: Samples, real_train: Samples, window_m: float, vtsyn_runs: list[Path],  # noqa: PLR0917
            where: tuple[Path, str, str], seed: int, over: Sampling,
            cache: SynthCache) -> list[tuple[str, Samples, Samples, str]]:  # fmt: skip
    """(name, evaluation-split samples, train-split samples, source) of each simple baseline."""
    from sovkit.vtsyn.eval import simple

    root, split, train_split = where
    out = [("class-mean", simple.class_mean(real_train, real.rows), simple.class_mean(real_train, real_train.rows),
            "real train windows")]  # fmt: skip
    if not vtsyn_runs:
        return out
    run = vtsyn_runs[0]  # the condition encoder's feature space, and the model to shuffle
    f_train, f_test = simple.image_features(run, root, real_train.rows, real.rows, cache=cache)
    nn_test = simple.nearest_neighbour(real_train, f_train, real.rows, f_test)
    nn_train = simple.nearest_neighbour(real_train, f_train, real_train.rows, f_train, leave_out_m=window_m)
    out.append(("nearest-neighbour", nn_test, nn_train, f"{run} (condition encoder)"))
    perm_test = simple.permutation(len(real.rows), seed)
    perm_train = simple.permutation(len(real_train.rows), seed + 1)
    device = str(cache.device)
    test = _join(real, over.synthesize(run, root, split, seed=seed, device=device, shuffle=perm_test, cache=cache),
                 "shuffled")  # fmt: skip
    train = over.synthesize(run, root, train_split, seed=seed + 1, device=device, shuffle=perm_train, cache=cache)
    for s in (test, train):
        for r in s.rows:
            r["model"] = f"{r.get('model')}+shuffled"
    out.append(("vtsyn-shuffled", test, train, f"{run} (image conditions permuted, speeds kept)"))
    return out


def load_results(path: str | Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(Path(path).read_text())
    return data
