"""The vehicle: a speed profile s(t), v(t), a(t) and a quarter car of the instrumented corner.

The speed profile is piecewise constant-acceleration, so distance is exact (no numerical
integration drifts between the simulator and the truth it reports). After its last phase
the profile repeats (a drive longer than the profile drives it again; a profile that ends
moving gets a final brake to standstill at 2.5 m/s²), and before t = 0 the vehicle stands
still at the start.

The quarter car (sprung mass on spring and damper, unsprung mass on the tire spring) is
linear and time-invariant, so it is discretised once (bilinear) and run with
``scipy.signal.sosfilt`` block by block with its state carried over.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import signal

from sovkit.errors import ConfigError
from sovkit.sim.scenario import Phase, Vehicle

G0 = 9.80665
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Piece:
    """Constant acceleration from ``t0`` for ``duration``: v = v0 + a (t - t0)."""

    t0: float
    duration: float
    s0: float
    v0: float
    a: float
    phase: str


def _pieces(phases: list[Phase]) -> list[Piece]:
    out: list[Piece] = []
    t = s = v = 0.0

    def add(duration: float, a: float, name: str) -> None:
        nonlocal t, s, v
        if duration <= 0:
            return
        out.append(Piece(t, duration, s, v, a, name))
        s += v * duration + 0.5 * a * duration**2
        v = max(0.0, v + a * duration)
        t += duration

    for i, p in enumerate(phases):
        where = f"speed[{i}]"
        if p.phase == "accelerate":
            target = float(p.to or 0.0)
            if target < v - 1e-9:
                raise ConfigError(f"{where}.to: {target} m/s is below the current {v:.2f} m/s; use brake")
            add((target - v) / p.accel, p.accel, p.phase)
            v = target
        elif p.phase == "brake":
            target = 0.0 if p.to is None else p.to
            if target > v + 1e-9:
                raise ConfigError(f"{where}.to: {target} m/s is above the current {v:.2f} m/s; use accelerate")
            add((v - target) / p.decel, -p.decel, p.phase)
            v = target
        elif p.phase == "cruise":
            if p.distance is not None:
                if v <= 0.0:
                    raise ConfigError(f"{where}.distance: cannot cruise a distance standing still")
                add(p.distance / v, 0.0, p.phase)
            else:
                add(float(p.duration or 0.0), 0.0, p.phase)
        elif p.phase == "stop":
            add(v / p.decel, -p.decel, "brake")
            v = 0.0
            add(float(p.duration or 0.0), 0.0, p.phase)
        else:  # creep: ramp to the creeping speed, hold it
            rate = 0.5
            add(abs(p.speed - v) / rate, rate if p.speed > v else -rate, p.phase)
            v = p.speed
            add(float(p.duration or 0.0), 0.0, p.phase)
    if v > 0.0:  # end at standstill, so a repeated profile has no speed jump
        add(v / 2.5, -2.5, "brake")
    if not out or t <= 0:
        raise ConfigError("speed: the profile has zero duration")
    return out


class SpeedProfile:
    """Vectorised s(t), v(t), a(t) of the reference point (t in scenario seconds)."""

    def __init__(self, phases: list[Phase]) -> None:
        self.pieces = _pieces(phases)
        last = self.pieces[-1]
        self.period = last.t0 + last.duration
        self.lap_distance = last.s0 + last.v0 * last.duration + 0.5 * last.a * last.duration**2
        self.end_speed = max(0.0, last.v0 + last.a * last.duration)
        self.start_speed = self.pieces[0].v0  # 0: a profile starts from standstill
        self._t0 = np.array([p.t0 for p in self.pieces])
        self._s0 = np.array([p.s0 for p in self.pieces])
        self._v0 = np.array([p.v0 for p in self.pieces])
        self._a = np.array([p.a for p in self.pieces])

    def _split(self, t: npt.ArrayLike) -> tuple[FloatArray, FloatArray, npt.NDArray[np.intp], FloatArray]:
        t = np.asarray(t, dtype=np.float64)
        rep = np.floor(t / self.period)
        local = t - rep * self.period
        k = np.clip(np.searchsorted(self._t0, local, side="right") - 1, 0, len(self.pieces) - 1)
        return t, rep, k, local - self._t0[k]

    def distance(self, t: npt.ArrayLike) -> FloatArray:
        """Path distance s (m) of the reference point at scenario time ``t`` (s)."""
        t, rep, k, tau = self._split(t)
        s = rep * self.lap_distance + self._s0[k] + self._v0[k] * tau + 0.5 * self._a[k] * tau**2
        return np.where(t < 0, 0.0, s)

    def speed(self, t: npt.ArrayLike) -> FloatArray:
        """Speed (m/s)."""
        t, _, k, tau = self._split(t)
        return np.where(t < 0, 0.0, np.maximum(0.0, self._v0[k] + self._a[k] * tau))

    def accel(self, t: npt.ArrayLike) -> FloatArray:
        """Longitudinal acceleration (m/s²)."""
        t, _, k, _ = self._split(t)
        return np.where(t < 0, 0.0, self._a[k])

    def phase_at(self, t: float) -> str:
        """Name of the phase at scenario time ``t``."""
        if t < 0:
            return "stop"
        return self.pieces[int(self._split(t)[2])].phase


class QuarterCar:
    """Road height under the tire -> unsprung-mass acceleration and tire load, at ``fs`` Hz.

    State x = [z_s, ż_s, z_u, ż_u]; the road input is the enveloped profile z_r under the
    contact patch. Outputs: z̈_u (m/s²) and the dynamic tire force k_t (z_r - z_u) (N).
    """

    def __init__(self, v: Vehicle, fs: float) -> None:
        ms, mu, ks, cs, kt = v.sprung_mass, v.unsprung_mass, v.spring_rate, v.damping, v.tire_rate
        a = np.array(
            [
                [0.0, 1.0, 0.0, 0.0],
                [-ks / ms, -cs / ms, ks / ms, cs / ms],
                [0.0, 0.0, 0.0, 1.0],
                [ks / mu, cs / mu, -(ks + kt) / mu, -cs / mu],
            ]
        )
        b = np.array([[0.0], [0.0], [0.0], [kt / mu]])
        c = np.array([a[3], [0.0, 0.0, -kt, 0.0]])
        d = np.array([[kt / mu], [kt]])
        self.static_load = (ms + mu) * G0
        self.body_hz = float(np.sqrt(ks / ms) / (2 * np.pi))
        self.wheel_hz = float(np.sqrt((ks + kt) / mu) / (2 * np.pi))
        self.sos: list[FloatArray] = []  # second-order sections: poles near z = 1 need them
        self.state: list[FloatArray] = []
        ad, bd, cd, dd, _ = signal.cont2discrete((a, b, c, d), 1.0 / fs, method="bilinear")
        for row in range(2):
            z, p, k = signal.ss2zpk(ad, bd, cd[row : row + 1], dd[row : row + 1])
            sos = np.asarray(signal.zpk2sos(z, p, k), dtype=np.float64)
            self.sos.append(sos)
            self.state.append(np.zeros((len(sos), 2)))
        self._started = False

    def step(self, road: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Advance by ``len(road)`` samples; returns (z̈_u [n], dynamic tire force [n])."""
        if not self._started:  # start in equilibrium on the first road height
            for i, sos in enumerate(self.sos):
                self.state[i] = signal.sosfilt_zi(sos) * road[0]
            self._started = True
        out = []
        for i, sos in enumerate(self.sos):
            y, self.state[i] = signal.sosfilt(sos, road, zi=self.state[i])
            out.append(np.asarray(y, dtype=np.float64))
        return out[0], out[1]
