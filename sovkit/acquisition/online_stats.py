"""Counters and running averages of online prediction: /diagnostics, the live status, the session summary."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from typing import Any

import numpy as np


@dataclass
class RoadScores:
    """Running sums of one road type's scores."""

    n: int = 0
    freq_ssim: float = 0.0
    squared_error: float = 0.0  # sum of rmse² (RMSE over the road = sqrt of the mean)
    classified: int = 0
    agree: int = 0

    def add(self, s: dict[str, Any]) -> None:
        self.n += 1
        self.freq_ssim += s["freq_ssim"]
        self.squared_error += s["rmse"] ** 2
        if s["predicted_class"]:
            self.classified += 1
            self.agree += int(s["predicted_class"] == s["realised_class"])

    def means(self) -> dict[str, float]:
        out = {"n": float(self.n), "freq_ssim": self.freq_ssim / max(self.n, 1),
               "rmse": float(np.sqrt(self.squared_error / max(self.n, 1)))}  # fmt: skip
        if self.classified:
            out["class_agreement"] = self.agree / self.classified
        return out


@dataclass
class OnlineStats:
    """What the online side did so far (thread-safe enough: ints and floats, one writer each)."""

    keyframes: int = 0
    predictions: int = 0
    deadlines_met: int = 0
    skipped_busy: int = 0  # a newer keyframe came while it waited for the model
    skipped_late: int = 0  # by the recent latencies its prediction would have missed the deadline
    skipped_slow: int = 0  # below the alignment's min_speed: no deadline, no window
    unscored: int = 0  # realised, but with no prediction (skipped) to score
    input_shed: int = 0  # records the online side's input queue shed (the log keeps them)
    failure: str = ""
    rejected_reasons: dict[str, int] = field(default_factory=dict)  # predicted, but no realised window
    roads: dict[str, RoadScores] = field(default_factory=dict)
    latencies_ms: deque[float] = field(default_factory=lambda: deque(maxlen=2000))
    compute_ms: deque[float] = field(default_factory=lambda: deque(maxlen=2000))

    def predicted(self, latency_ns: int, met: bool, compute_ns: int) -> None:
        self.predictions += 1
        self.deadlines_met += int(met)
        self.latencies_ms.append(latency_ns / 1e6)
        self.compute_ms.append(compute_ns / 1e6)

    def scored(self, road: str, s: dict[str, Any], met: bool) -> None:
        self.roads.setdefault(road, RoadScores()).add(s)
        self.roads.setdefault("all", RoadScores()).add(s)

    def as_dict(self) -> dict[str, Any]:
        """Flat key/values (DiagnosticArray values, the summary's ``vtsyn`` entry)."""
        lat = np.asarray(self.latencies_ms)
        out: dict[str, Any] = {
            "keyframes": self.keyframes,
            "predictions": self.predictions,
            "deadlines_met": self.deadlines_met,
            "skipped_busy": self.skipped_busy,
            "skipped_late": self.skipped_late,
            "skipped_slow": self.skipped_slow,
            "unscored": self.unscored,
            "input_shed": self.input_shed,
            "latency_ms_median": round(float(np.median(lat)), 1) if len(lat) else "",
            "latency_ms_p99": round(float(np.percentile(lat, 99)), 1) if len(lat) else "",
            "compute_ms_median": round(float(np.median(self.compute_ms)), 1) if self.compute_ms else "",
        }
        for reason, n in sorted(self.rejected_reasons.items()):
            out[f"no_window {reason}"] = n
        for road, r in sorted(self.roads.items()):
            for k, v in r.means().items():
                out[f"{k} {road}"] = int(v) if k == "n" else round(v, 4)
        if self.failure:
            out["warning"] = self.failure  # WARN in /diagnostics; the recording itself is not degraded
        return out

    def line(self) -> str:
        """One status line: predictions, deadlines, latency, running scores."""
        d = self.as_dict()
        a = self.roads.get("all")
        score = f", freq ssim {a.means()['freq_ssim']:.3f}, RMSE {a.means()['rmse']:.2f}" if a else ""
        return (f"vtsyn: {self.predictions}/{self.keyframes} keyframes predicted, {self.deadlines_met} on time, "
                f"median {d['latency_ms_median']} ms{score}")  # fmt: skip
