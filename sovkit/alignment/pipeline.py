"""Align logs into a dataset: per log in a worker process, merged by the parent."""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.alignment.dataset import DatasetWriter, LogPairs, SplitParams, sha256_file
from sovkit.alignment.labels import LabelRow, labels_for
from sovkit.alignment.odometry import Odometry, drift_report, enu_from_wgs84
from sovkit.alignment.streams import Streams, load_streams
from sovkit.alignment.windows import WindowParams, cut_windows
from sovkit.errors import LogFormatError, SovError


def lever_arm(streams: Streams, params: WindowParams) -> float:
    """x_reference - x_wheel from the log's geometry (0 for unknown positions)."""
    g = streams.geometry
    x_wheel = float(g.get("wheels", {}).get(streams.wheel, {}).get("x", 0.0))
    if params.reference == "camera":
        x_ref = float(g.get("cameras", {}).get(streams.camera, {}).get("x", 0.0))
    elif params.reference == "antenna":
        x_ref = float(g.get("gnss_antenna", {}).get("x", 0.0))
    else:
        x_ref = x_wheel
    return x_ref - x_wheel


def align_streams(streams: Streams, params: WindowParams) -> tuple[Any, Odometry, dict[str, float]]:
    """Windows of one drive, its odometry and the speed-vs-position drift report."""
    odo = Odometry.from_speed(streams.gnss_t, streams.speed, streams.course_deg)
    drift: dict[str, float] = {}
    if len(streams.fix_t) > 2:
        enu = enu_from_wgs84(streams.fix_lla[:, 0], streams.fix_lla[:, 1], streams.fix_lla[:, 2])
        drift = drift_report(odo, Odometry.from_positions(streams.fix_t, enu))
    has_labels = bool(streams.labels)
    res = cut_windows(
        odo,
        streams.tactile_t,
        streams.tactile,
        streams.frame_t,
        params,
        lever_m=lever_arm(streams, params),
        quality_t_ns=streams.quality_t if len(streams.quality_t) else None,
        quality=streams.quality if len(streams.quality) else None,
        labels_at=streams.label_at if has_labels else None,
    )
    return res, odo, drift


def align_log(path: str | Path, params: WindowParams, labels: list[LabelRow] | None = None) -> LogPairs:
    """All pairs of one log (run in a worker)."""
    path = Path(path)
    sha = sha256_file(path)
    try:
        streams = load_streams(path, wheel=params.wheel, camera=params.camera)
        if labels is not None and len(streams.tactile_t):
            starts, values = labels_for(labels, path.name, int(streams.tactile_t[0]))
            streams.label_t, streams.labels = np.asarray(starts, dtype=np.int64), values
    except SovError as exc:
        return LogPairs(path.name, sha, [], np.zeros((0, 3, params.length), np.float32), [], error=str(exc))
    res, _, drift = align_streams(streams, params)

    def quality_at(t: int) -> int:
        if not len(streams.quality):
            return -1
        return int(streams.quality[max(int(np.searchsorted(streams.quality_t, t, side="right")) - 1, 0)])

    rows, jpegs = [], []
    for w, k in zip(res.windows, res.keyframes, strict=True):
        road, light = streams.label_at([w.t0_ns])[0]
        rows.append(
            {
                "source": path.name,
                "t0_ns": w.t0_ns,
                "t1_ns": w.t1_ns,
                "t2_ns": w.t2_ns,
                "s0_m": w.s0_m,
                "speed_mps": w.speed_mps,
                "samples": w.samples,
                "road_type": road,
                "lighting": light,
                "fix_quality": quality_at(w.t0_ns),
                "segment": 0,
            }
        )
        jpegs.append(streams.jpeg(k))
    tactile = np.stack([w.data for w in res.windows]) if res.windows else np.zeros((0, 3, params.length), np.float32)
    drift["truncated"] = float(streams.truncated)
    return LogPairs(
        path.name, sha, rows, tactile, jpegs, dict(res.rejected), len(res.windows) + sum(res.rejected.values()), drift
    )


def align_logs(
    logs: Sequence[str | Path],
    out: str | Path,
    params: WindowParams,
    splits: SplitParams,
    *,
    workers: int = 1,
    progress: Callable[[str], None] | None = None,
    labels: list[LabelRow] | None = None,
) -> dict[str, Any]:
    """Align ``logs`` into the dataset ``out`` (incremental); returns a summary."""
    settings = asdict(params)
    if labels is not None:  # a labels file changes the pairs: it is part of the parameters
        settings["labels"] = [asdict(r) for r in labels]
    writer = DatasetWriter(out, settings, params.length)
    todo, skipped = [], []
    for log in logs:
        p = Path(log)
        if not p.is_file():
            raise LogFormatError(f"{p}: no such log")
        if writer.up_to_date(p.name, sha256_file(p)):
            skipped.append(p.name)
        else:
            todo.append(p)
    results: list[LogPairs] = []
    if workers > 1 and len(todo) > 1:
        with ProcessPoolExecutor(max_workers=min(workers, len(todo), os.cpu_count() or 1)) as pool:
            for pairs in pool.map(align_log, todo, [params] * len(todo), [labels] * len(todo)):
                results.append(pairs)
                if progress:
                    progress(pairs.source)
    else:
        for p in todo:
            results.append(align_log(p, params, labels))
            if progress:
                progress(p.name)
    failed = {r.source: r.error for r in results if r.error}
    added = writer.add([r for r in results if not r.error], splits) if any(not r.error for r in results) else 0
    return {
        "added_pairs": added,
        "aligned": [r.source for r in results if not r.error],
        "skipped": skipped,
        "failed": failed,
        "pairs": writer.manifest["pairs"],
    }
