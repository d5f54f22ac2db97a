"""One data transform for every generator: m/s² windows <-> the models' normalised units.

vtSyn and the three baselines (CGAN, CVAE, DiffWave) all train on what
:class:`TactileTransform` makes of the train split and all turn their outputs back into m/s²
with it, so Tables II-III compare generators, not preprocessing (issue 29, item 2):

- the speed input of a pair is :func:`sovkit.alignment.dataset.condition_speed` (the RTK
  speed at the keyframe's exposure, what live prediction has), never the future-window mean;
- with ``data.speed_norm`` each window is divided by g + v²/r at that speed (docs/physics.md);
- with ``data.target: residual`` the model sees the window minus its wheel-synchronous part
  (the dataset's ``road.npy`` when aligned with ``channels: both``) and a per-speed template
  of that part (:class:`SyncTemplate`) is added back at a random wheel phase;
- then each channel is divided by ``scale`` (the ``data.scale_percentile`` of |x| on the
  train split), so the models' units are roughly [-1, 1].

No torch here: evaluation and the baselines' generation use it from numpy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.dataset import PairedDataset, condition_speed
from sovkit.vtsyn.models.template import SyncTemplate, pick, split_sync

if TYPE_CHECKING:
    from sovkit.vtsyn.training.config import DataConfig

F32 = npt.NDArray[np.float32]
G = 9.81


def speed_gain(speed: npt.ArrayLike, radius: float) -> F32:
    """[B] m/s -> [B] m/s²: g + v²/r, the size of what every window carries at that speed (docs/physics.md §4)."""
    v = np.asarray(speed, dtype=np.float32)
    return (G + v * v / radius).astype(np.float32)


def speeds_of(rows: Sequence[dict[str, Any]]) -> F32:
    """The condition speed (m/s) of dataset rows [N]: the speed at each keyframe's exposure."""
    return np.asarray([condition_speed(r) for r in rows], dtype=np.float32)


def percentile_scale(x: F32, percentile: float) -> F32:
    """Per-channel ``percentile`` of |x| over windows [n, 3, L] -> [3] (floored at 1e-6)."""
    scale = np.percentile(np.abs(x).transpose(1, 0, 2).reshape(x.shape[1], -1), percentile, axis=1)
    return np.asarray(np.maximum(scale, 1e-6), dtype=np.float32)


@dataclass
class TactileTransform:
    """Fitted on a train split (:meth:`fit`); stored in every generator's checkpoint (:meth:`state`)."""

    scale: F32  # [3], model units per m/s² (after the speed gain)
    wheel_radius: float | None  # not None: windows are divided by speed_gain(v, wheel_radius)
    template: SyncTemplate | None  # not None: the model sees the road residual (target: residual)

    @classmethod
    def fit(cls, data: DataConfig, base: PairedDataset) -> TactileTransform:
        """From (at most 2,000 evenly spaced) windows of ``base`` (a split of a dataset)."""
        idx = np.sort(np.asarray(base.indices, dtype=np.int64)[pick(len(base.indices))])
        raw = np.asarray(base.tactile[idx], dtype=np.float32)
        road = None if base.road is None else np.asarray(base.road[idx], dtype=np.float32)
        return cls.fit_windows(data, [base.rows[j] for j in idx], raw, road)

    @classmethod
    def fit_windows(
        cls, data: DataConfig, rows: Sequence[dict[str, Any]], raw: F32, road: F32 | None
    ) -> TactileTransform:
        """From chosen windows [n, 3, L] (m/s²), their index rows and road residuals (training from shards)."""
        v = speeds_of(rows)
        radius = data.wheel_radius_m if data.speed_norm else None
        gains = np.ones(len(v), np.float32) if radius is None else speed_gain(v, radius)
        template = None
        if data.target == "residual":
            sync, raw = split_sync(raw, road)
            template = SyncTemplate.fit(sync, v, gains)
        scale = percentile_scale(raw / gains[:, None, None], data.scale_percentile)
        return cls(scale, radius, template)

    @property
    def target(self) -> str:
        """``signal`` (the whole window, the paper) or ``residual``."""
        return "signal" if self.template is None else "residual"

    def speed_factor(self, speed: npt.ArrayLike) -> F32:
        """[N]: speed_gain of these speeds (ones without speed normalisation)."""
        v = np.atleast_1d(np.asarray(speed, dtype=np.float32))
        return np.ones(len(v), np.float32) if self.wheel_radius is None else speed_gain(v, self.wheel_radius)

    def gain(self, speed: npt.ArrayLike) -> F32:
        """[N, 3, 1]: m/s² per model unit for windows at these speeds."""
        return (self.speed_factor(speed)[:, None, None] * self.scale[None, :, None]).astype(np.float32)

    def to_model(self, windows: F32, speed: npt.ArrayLike, road: F32 | None = None) -> F32:
        """m/s² windows [N, 3, L] (their ``road`` residuals if the dataset has them) -> model units."""
        x = np.asarray(windows, dtype=np.float32)
        if self.template is not None:
            x = split_sync(x, None if road is None else np.asarray(road, dtype=np.float32))[1]
        return (x / self.gain(speed)).astype(np.float32)

    def from_model(self, x: F32, speed: npt.ArrayLike, rng: np.random.Generator) -> F32:
        """Model output [N, 3, L] -> m/s² (with the template at a random wheel phase for ``residual``)."""
        v = np.atleast_1d(np.asarray(speed, dtype=np.float32))
        w = (np.asarray(x, dtype=np.float32) * self.gain(v)).astype(np.float32)
        if self.template is not None:
            w += self.template.render(v, self.speed_factor(v), w.shape[-1], rng)
        return w

    def state(self) -> dict[str, Any]:
        """Numbers only (checkpoint ``extra``: the keys vtSyn runs have always stored)."""
        return {
            "scale": [float(s) for s in self.scale],
            "wheel_radius": self.wheel_radius,
            "template": None if self.template is None else self.template.state(),
        }

    @classmethod
    def from_state(cls, extra: dict[str, Any]) -> TactileTransform:
        """From a checkpoint's ``extra`` (a run made before this module: no radius, no template)."""
        t = extra.get("template")
        return cls(
            np.asarray(extra["scale"], dtype=np.float32),
            extra.get("wheel_radius"),
            None if t is None else SyncTemplate.from_state(t),
        )
