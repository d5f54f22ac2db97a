"""Alignment accuracy against simulator truth (``/sim/truth``): window position and shape.

For each accepted window: the road range the camera saw at the keyframe's true capture
time is [D(t0) + x_ref + d_near, D(t0) + x_ref + d_far] (D: true path distance of the
vehicle reference point). The range the wheel really covered in the cut time span is
[D(t1) + x_wheel, D(t2) + x_wheel]; the differences are the start/end position errors. The
window's shape is compared with the recorded samples placed at their *true* road positions
and resampled onto the intended grid (Pearson correlation per axis).
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.alignment.pipeline import align_streams, lever_arm
from sovkit.alignment.streams import load_streams
from sovkit.alignment.windows import WindowParams, resample
from sovkit.sim.truth import read_truth


def evaluate(path: str | Path, params: WindowParams) -> dict[str, Any]:
    """Errors of every window of a simulated log; summary statistics in the result."""
    streams = load_streams(path, wheel=params.wheel, camera=params.camera)
    truth = read_truth(path)
    res, _ = align_streams(streams, params)
    g = streams.geometry
    x_wheel = float(g.get("wheels", {}).get(streams.wheel, {}).get("x", 0.0))
    x_ref = lever_arm(streams, params) + x_wheel
    tire = next(d for d in truth.devices.values() if d.topic == f"/tire/{streams.wheel}/accel")
    cam = next(d for d in truth.devices.values() if d.topic == f"/camera/{streams.camera}/image/compressed")
    cam_true = dict(zip(cam.sequence.tolist(), cam.true_ns.tolist(), strict=True))
    pos_by_seq = dict(zip(tire.sequence.tolist(), tire.distance_m.tolist(), strict=True))
    sample_pos = np.array([pos_by_seq.get(int(q), np.nan) for q in streams.tactile_seq]) + x_wheel
    span = params.d_far - params.d_near
    start_err, end_err, corr, speeds = [], [], [], []
    for w, k in zip(res.windows, res.keyframes, strict=True):
        t0_true = cam_true[int(streams.frames.sequence[k])]
        d0 = float(truth.distance_at(t0_true))
        want = d0 + x_ref + params.d_near
        start_err.append(float(truth.distance_at(w.t1_ns)) + x_wheel - want)
        end_err.append(float(truth.distance_at(w.t2_ns)) + x_wheel - (want + span))
        sel = (sample_pos >= want - 1.0) & (sample_pos <= want + span + 1.0)
        ref = resample(sample_pos[sel] - want, streams.tactile[sel], params.length, span)
        corr.append([float(np.corrcoef(w.data[c], ref[c])[0, 1]) for c in range(3)])
        speeds.append(w.speed_mps)
    se, ee, cc = np.abs(start_err), np.abs(end_err), np.array(corr).reshape(-1, 3)
    return {
        "windows": len(res.windows),
        "rejected": dict(res.rejected),
        "start_mae_m": float(se.mean()) if len(se) else float("nan"),
        "end_mae_m": float(ee.mean()) if len(ee) else float("nan"),
        "start_max_m": float(se.max()) if len(se) else float("nan"),
        "end_max_m": float(ee.max()) if len(ee) else float("nan"),
        "corr_mean": cc.mean(axis=0).tolist() if len(cc) else [],
        "corr_min": cc.min(axis=0).tolist() if len(cc) else [],
        "mean_speed_mps": float(np.mean(speeds)) if speeds else float("nan"),
        "odometry": dict(Counter(w.odometry for w in res.windows)),
        "per_window": {  # for selections (inside an outage, by speed)
            "t0_ns": [w.t0_ns for w in res.windows],
            "scenario_t0_s": [(w.t0_ns - truth.stamp_ns[0]) / 1e9 for w in res.windows],
            "speed_mps": speeds,
            "start_err_m": start_err,
            "end_err_m": end_err,
            "corr": cc.tolist(),
            "odometry": [w.odometry for w in res.windows],
        },
    }
