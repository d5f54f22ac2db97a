"""``/vtsyn/predicted`` (sov_msgs/msg/TactilePrediction) and ``/vtsyn/score`` (sov_msgs/msg/PredictionScore)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sovkit.record import Record, TopicSpec
from sovkit.schemas.registry import encoder, header, stamp

if TYPE_CHECKING:
    from sovkit.alignment.streaming import Realised


@dataclass
class Keyframe:
    """A live keyframe on its way through the model."""

    key: int
    t0_ns: int
    jpeg: bytes
    speed_mps: float
    deadline_ns: int
    label: tuple[str, str]
    window: npt.NDArray[np.float32] | None = None
    latency_ns: int = 0
    compute_ns: int = 0
    met: bool = False


PREDICTED_SPEC = TopicSpec("/vtsyn/predicted", "sov_msgs/msg/TactilePrediction")
SCORE_SPEC = TopicSpec("/vtsyn/score", "sov_msgs/msg/PredictionScore")


def prediction_record(kf: Keyframe, window: npt.NDArray[np.float32], meta: dict[str, Any], log_time: int,
                      sequence: int) -> Record:  # fmt: skip
    """The prediction of keyframe ``kf``: stamped t0, written at ``log_time`` (when it was ready).

    ``meta``: model, sampler, steps, wheel, lever_arm_m, d_near_m, d_far_m.
    """
    w = np.ascontiguousarray(window, dtype=np.float32)
    data = encoder(PREDICTED_SPEC.schema_name)(
        {
            "header": header(kf.t0_ns, meta["wheel"]),
            **{k: v for k, v in meta.items() if k != "wheel"},
            "keyframe": kf.key,
            "speed_mps": kf.speed_mps,
            "deadline": stamp(kf.deadline_ns),
            "latency_ms": kf.latency_ns / 1e6,
            "compute_ms": kf.compute_ns / 1e6,
            "deadline_met": kf.met,
            "channels": w.shape[0],
            "length": w.shape[1],
            "window": w.ravel().tolist(),
        }
    )
    return Record(PREDICTED_SPEC.topic, log_time, kf.t0_ns, data, sequence)


def score_record(kf: Keyframe, r: Realised, s: dict[str, Any], model_id: str, log_time: int, *,
                 sequence: int) -> Record:  # fmt: skip
    """The score of keyframe ``kf``'s prediction against its realised window ``r``."""
    assert r.window is not None
    data = encoder(SCORE_SPEC.schema_name)(
        {
            "header": header(kf.t0_ns, ""),
            "model": model_id,
            "keyframe": kf.key,
            "road_type": kf.label[0],
            "lighting": kf.label[1],
            "t1": stamp(r.window.t1_ns),
            "t2": stamp(r.window.t2_ns),
            "speed_mps": r.window.speed_mps,
            "freq_ssim": s["freq_ssim"],
            "rmse": s["rmse"],
            "predicted_class": s["predicted_class"],
            "realised_class": s["realised_class"],
            "classes_agree": bool(s["predicted_class"]) and s["predicted_class"] == s["realised_class"],
            "latency_ms": kf.latency_ns / 1e6,
            "deadline_met": kf.met,
        }
    )
    return Record(SCORE_SPEC.topic, log_time, kf.t0_ns, data, sequence)
