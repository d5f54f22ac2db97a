"""Table II of a drive's online scores: ``sov evaluate --log LOG`` (``/vtsyn/score`` of `sov record --predict`).

Per road type (the label at each keyframe) and for all roads: RMSE (root of the mean squared
error over windows), freq ssim (mean), how often the road-type classifier gave the prediction
and the realised window the same class, and the share of predictions that met their deadline,
each with a bootstrap interval (:mod:`sovkit.vtsyn.eval.bootstrap`); plus the recorder's counters
from the session summary. numpy only (no torch needed).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.acquisition.reader import LogReader
from sovkit.errors import LogFormatError
from sovkit.schemas.registry import decoder
from sovkit.vtsyn.eval.bootstrap import bootstrap, mean_of, root_mean_of
from sovkit.vtsyn.eval.tables import _md, cell

ALL = "all"
PREDICT_METADATA = "sov_predict"  # metadata of a `sov predict` copy: run, model, counters (JSON)
FIELDS = ("model", "road_type", "freq_ssim", "rmse", "predicted_class", "realised_class", "classes_agree",
          "deadline_met", "latency_ms")  # fmt: skip
COUNTERS = ("keyframes", "predictions", "deadlines_met", "skipped_busy", "skipped_late", "latency_ms_median",
            "latency_ms_p99")  # fmt: skip
ROWS = {"rmse": "RMSE (m/s²) ↓", "freq_ssim": "freq ssim ↑", "class_agreement": "classes agree ↑",
        "deadline_met": "on time ↑"}  # fmt: skip


def read_scores(path: str | Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The ``/vtsyn/score`` messages of a log as dicts, and the summary's ``vtsyn`` counters."""
    dec = decoder("sov_msgs/msg/PredictionScore")
    reader = LogReader(path)
    rows = []
    for _, m in reader.messages(["/vtsyn/score"]):
        s = dec(m.data)
        rows.append({k: getattr(s, k) for k in FIELDS})
    meta = reader.contents.metadata
    if PREDICT_METADATA in meta:  # a `sov predict` copy: its replay's counters
        counters = json.loads(meta[PREDICT_METADATA].get("counters", "{}"))
    else:  # recorded live: the session summary's
        counters = json.loads(meta.get("sov_session_summary", {}).get("devices", "{}")).get("vtsyn", {})
    if not rows and not counters:
        raise LogFormatError(f"{path}: no /vtsyn/score (record with --predict RUN, or run `sov predict` on it)")
    return rows, counters


def log_table(rows: list[dict[str, Any]], *, resamples: int = 200, seed: int = 0) -> dict[str, dict[str, Any]]:
    """{road: {metric: Estimate dict}} over the scored keyframes."""
    roads = sorted({r["road_type"] or "unlabelled" for r in rows})
    out: dict[str, dict[str, Any]] = {}
    for road in [*roads, ALL]:
        mine = [r for r in rows if road == ALL or (r["road_type"] or "unlabelled") == road]
        sq = np.array([r["rmse"] ** 2 for r in mine], np.float64)
        ssim = np.array([r["freq_ssim"] for r in mine], np.float64)
        met = np.array([float(r["deadline_met"]) for r in mine], np.float64)
        est = {
            "rmse": bootstrap(root_mean_of(sq), len(mine), resamples=resamples, seed=seed),
            "freq_ssim": bootstrap(mean_of(ssim), len(mine), resamples=resamples, seed=seed),
            "deadline_met": bootstrap(mean_of(met), len(mine), resamples=resamples, seed=seed),
        }
        clf = [r for r in mine if r["predicted_class"]]
        if clf:
            agree = np.array([float(r["classes_agree"]) for r in clf])
            est["class_agreement"] = bootstrap(mean_of(agree), len(clf), resamples=resamples, seed=seed)
        out[road] = {k: e.as_dict() for k, e in est.items()} | {"n": len(mine)}
    return out


def log_report(path: str | Path, *, resamples: int = 200, seed: int = 0) -> dict[str, Any]:
    """Everything ``sov evaluate --log`` prints."""
    rows, counters = read_scores(path)
    models = sorted({r["model"] for r in rows})
    return {"log": str(path), "models": models, "scored": len(rows), "counters": counters,
            "table2": log_table(rows, resamples=resamples, seed=seed)}  # fmt: skip


def log_report_text(results: dict[str, Any]) -> str:
    """Table II layout: metric rows, road-type columns, then the drive's counters."""
    t = results["table2"]
    roads = [r for r in t if r != ALL] + [ALL]
    rows = [[label, *(cell(t[r].get(metric)) for r in roads)] for metric, label in ROWS.items()]
    rows.append(["windows", *(str(t[r]["n"]) for r in roads)])
    c = results["counters"]
    counts = ", ".join(f"{k} {c[k]}" for k in COUNTERS if k in c)
    head = f"{results['log']}: {results['scored']} scored keyframes, model {', '.join(results['models']) or '-'}"
    return f"{head}\n\n{_md(['metric', *roads], rows)}\n\n{counts}\n"
