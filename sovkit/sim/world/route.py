"""The route and the road constants shared by the height field and the road-type features.

ISO 8608 class levels, the texel grid and tile size, per-segment Gd(n0), the seeded random
generators, and :class:`Route` (segments laid end to end, repeating).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from sovkit.sim.scenario import Scenario, Segment

FloatArray = npt.NDArray[np.float64]

N0 = 0.1  # cycles/m
GD_UNIT = 1e-6  # m³: unit fields have Gd(n0) = 1e-6
ISO_GD = {c: 16e-6 * 4**i for i, c in enumerate("ABCDEFGH")}
ROAD_CLASS = {"asphalt": "A", "cement": "A-B", "brick": "B", "dirt": "C", "gravel": "D", "muddy": "D-E"}
DX = 0.02  # texel (m), along and across
TILE_LEN = 16.0  # m
NX = round(TILE_LEN / DX)  # 800 rows per tile
WIDTH = 10.24  # m across (y from -5.12 to +5.12, left positive)
NY = round(WIDTH / DX)  # 512 columns
SEAM = 0.5  # m, cross-fade between segments


def class_gd(iso_class: str) -> float:
    """Gd(n0) (m³) of a class 'A'..'H' or of a range 'A-B' (geometric mean of the two)."""
    parts = iso_class.split("-")
    return float(np.exp(np.mean([np.log(ISO_GD[p]) for p in parts])))


def segment_gd(seg: Segment) -> float:
    """Gd(n0) of a segment: its ``iso_class`` or its road type's default class."""
    return class_gd(seg.iso_class or ROAD_CLASS[seg.road])


def iso_psd(n: npt.ArrayLike, gd0: float, w: float = 2.0) -> FloatArray:
    """ISO 8608 one-sided displacement PSD (m³) at spatial frequency ``n`` (cycles/m)."""
    return gd0 * (np.asarray(n, dtype=np.float64) / N0) ** -w


def seeded_rng(seed: int, *key: int) -> np.random.Generator:
    """A generator seeded by (scenario seed, key...): any tile or segment can be rebuilt alone."""
    return np.random.default_rng([seed & 0xFFFFFFFF, *[k & 0xFFFFFFFF for k in key]])


class Route:
    """Segments laid end to end along s; the route repeats (lap 1, 2, ... and -1 before 0)."""

    def __init__(self, scenario: Scenario) -> None:
        self.segments = scenario.route
        lengths = np.array([s.length for s in scenario.route])
        self.starts = np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
        self.length = float(lengths.sum())
        self.n = len(lengths)

    def locate(self, s: npt.ArrayLike) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], FloatArray]:
        """Per distance: global segment index (lap * n + j), local index j, distance into it."""
        s = np.asarray(s, dtype=np.float64)
        lap = np.floor(s / self.length)
        u = s - lap * self.length
        j = np.clip(np.searchsorted(self.starts, u, side="right") - 1, 0, self.n - 1)
        return (lap.astype(np.int64) * self.n + j), j.astype(np.int64), u - self.starts[j]

    def segment(self, k: int) -> Segment:
        """Segment of global index ``k``."""
        return self.segments[k % self.n]

    def bounds(self, k: int) -> tuple[float, float]:
        """[start, end) in s of global segment ``k``."""
        lap, j = divmod(k, self.n)
        start = lap * self.length + float(self.starts[j])
        return start, start + self.segments[j].length
