"""ADXL375 raw counts -> m/s² in the tire frame (calibration and axis mapping)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

G0 = 9.80665  # m/s² per g
LSB_G = 0.049  # g per LSB (datasheet: 49 mg/LSB, 20.5 LSB/g typical)
FULL_SCALE_G = 200.0
COUNT_MAX = int(FULL_SCALE_G / LSB_G)  # 4081: what the sensor saturates at
AXIS_NAMES = ("radial", "tangential", "lateral")
_AXIS_INDEX = {"x": 0, "y": 1, "z": 2}


@dataclass(frozen=True)
class TireCalibration:
    """Per-sensor-axis offset (counts) and scale, and the sensor axis behind each tire axis.

    ``axes`` lists, for the tire frame's (radial, tangential, lateral), which sensor axis
    feeds it and with what sign, e.g. ``["+z", "-x", "+y"]``.
    """

    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    axes: list[str] = field(default_factory=lambda: ["+x", "+y", "+z"])

    def __post_init__(self) -> None:
        letters = [a.lstrip("+-") for a in self.axes]
        if (
            len(self.axes) != 3
            or sorted(letters) != ["x", "y", "z"]
            or any(a[0] not in "+-xyz" or len(a) > 2 for a in self.axes)
        ):
            raise ValueError(
                f"axes {self.axes!r}: expected a permutation of x, y, z with optional signs, "
                "e.g. ['+z', '-x', '+y'] for (radial, tangential, lateral)"
            )


class CountScaler:
    """Vectorised conversion of raw counts [n, 3] to tire-frame m/s² [n, 3]."""

    def __init__(self, cal: TireCalibration) -> None:
        self.offset = np.asarray(cal.offset, dtype=np.float64)
        gain = np.asarray(cal.scale, dtype=np.float64) * LSB_G * G0
        self.index = np.array([_AXIS_INDEX[a.lstrip("+-")] for a in cal.axes])
        sign = np.array([-1.0 if a.startswith("-") else 1.0 for a in cal.axes])
        self.gain = gain[self.index] * sign
        self.offset = self.offset[self.index]
        self._in_order = self.index.tolist() == [0, 1, 2]

    def __call__(self, counts: npt.NDArray[np.int16] | npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """Counts in sensor order -> m/s² in (radial, tangential, lateral) order."""
        ordered = counts if self._in_order else counts.take(self.index, axis=1)  # take: 3x a fancy index
        out: npt.NDArray[np.float64] = ordered.astype(np.float64)
        out -= self.offset
        out *= self.gain
        return out

    @staticmethod
    def quantisation_variance() -> float:
        """Variance (m/s²)² of the 49 mg quantisation step (uniform: LSB²/12)."""
        return float((LSB_G * G0) ** 2 / 12.0)
