"""Table II (RMSE, FID, freq ssim per road type) and Table III (downstream classifier) with intervals.

``units`` (one id per window, :func:`sovkit.vtsyn.eval.bootstrap.units_of` of the dataset rows)
makes every interval resample whole road stretches; without it windows are resampled one by
one, which overlapping windows make far too narrow (:mod:`sovkit.vtsyn.eval.bootstrap`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.vtsyn.eval.bootstrap import bootstrap, half_sampling, mean_of, root_mean_of
from sovkit.vtsyn.eval.scores import classification_scores, confusion, frechet_distance, freq_ssim, squared_error

ALL = "all"
TABLE2_METRICS = ("rmse", "rmse_norm", "fid", "freq_ssim")
TABLE3_METRICS = ("accuracy", "precision", "recall", "f1", "precision_macro", "recall_macro", "f1_macro")


def road_groups(roads: Sequence[str]) -> dict[str, npt.NDArray[np.int64]]:
    """Indices per road type (sorted) and ``all``."""
    labels = np.asarray(roads)
    groups = {str(r): np.flatnonzero(labels == r) for r in sorted(set(labels.tolist()))}
    return {**groups, ALL: np.arange(len(labels), dtype=np.int64)}


def table_two(real: npt.NDArray[np.float32], synthetic: npt.NDArray[np.float32], real_features: npt.NDArray[np.float32],
              synthetic_features: npt.NDArray[np.float32], roads: Sequence[str], *, resamples: int = 200,
              seed: int = 0, units: npt.ArrayLike | None = None,
              scale: npt.ArrayLike | None = None) -> dict[str, dict[str, dict[str, Any]]]:  # fmt: skip
    """{road: {metric: Estimate dict}} for windows paired by image (row i of both arrays).

    RMSE and freq ssim: cluster bootstrap over ``units`` (one id per row; None: per window);
    FID: half-sampling of the units, centred on the full-set FID (duplicates would inflate it).
    ``scale`` [3] (m/s² per unit, :func:`sovkit.vtsyn.eval.evaluate.normalised_scale`) adds
    ``rmse_norm``: the RMSE of both windows divided by it per channel (the paper's units).
    """
    se, fs = squared_error(real, synthetic), freq_ssim(real, synthetic)
    div = None if scale is None else np.asarray(scale, np.float64)[None, :, None]
    se_n = None if div is None else squared_error(real / div, synthetic / div)
    unit = None if units is None else np.asarray(units)
    if unit is not None and unit.shape != (len(se),):
        raise ValueError(f"units has shape {unit.shape}, expected ({len(se)},): one unit id per window")
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for road, idx in road_groups(roads).items():
        fa, fb = real_features[idx], synthetic_features[idx]

        def fid(i: npt.NDArray[np.int64], fa: Any = fa, fb: Any = fb) -> float:
            return frechet_distance(fa[i], fb[i])

        kw: dict[str, Any] = {"resamples": resamples, "seed": seed, "units": None if unit is None else unit[idx]}
        out[road] = {
            "rmse": bootstrap(root_mean_of(se[idx]), len(idx), **kw).as_dict(),
            "fid": half_sampling(fid, len(idx), floor=0.0, **kw).as_dict(),
            "freq_ssim": bootstrap(mean_of(fs[idx]), len(idx), **kw).as_dict(),
        }
        if se_n is not None:
            out[road]["rmse_norm"] = bootstrap(root_mean_of(se_n[idx]), len(idx), **kw).as_dict()
    return out


def table_three(y_true: npt.NDArray[np.int64], y_pred: npt.NDArray[np.int64], classes: Sequence[str], *,
                resamples: int = 200, seed: int = 0, units: npt.ArrayLike | None = None) -> dict[str, Any]:  # fmt: skip
    """Scores of one classifier on the real test windows: {metric: Estimate dict, confusion, classes}.

    ``units``: one id per entry of ``y_true`` (filtered like it), for a cluster bootstrap.
    """
    n = len(classes)

    def stat(key: str) -> Any:
        return lambda i: classification_scores(confusion(y_true[i], y_pred[i], n))[key]

    kw: dict[str, Any] = {"resamples": resamples, "seed": seed, "units": units}
    out: dict[str, Any] = {k: bootstrap(stat(k), len(y_true), **kw).as_dict() for k in TABLE3_METRICS}
    out["confusion"] = confusion(y_true, y_pred, n).tolist()
    out["classes"] = list(classes)
    counts = np.bincount(y_true, minlength=n)
    out["majority_rate"] = float(counts.max() / max(len(y_true), 1))
    out["chance_rate"] = 1.0 / n
    return out
