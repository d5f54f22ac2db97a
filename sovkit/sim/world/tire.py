"""The in-tire ADXL375: what a sensor on the inner liner of a rolling wheel measures.

Synthesised at ``synth_rate`` (10 kHz) in blocks on a fixed grid of scenario time, then
low-passed by a zero-phase FIR at the sensor's bandwidth and read at any time by linear
interpolation, so the sample times of a device (with its own clock) can be anything.
Per block, in the sensor frame (radial towards the axle, tangential in the direction the
sensor moves around the axle, lateral):

* centripetal ω² r_s with ω = v/R_e: the wheel turns once per 2πR_e, so the dominant
  frequency of the signal is v/(2πR_e);
* gravity turning with the wheel (radial G cos θ, tangential G sin θ, θ = 0 at the
  bottom), and the vehicle's longitudinal acceleration seen in the rotating frame;
* the contact patch once per revolution: radial drops to ~0 inside the patch and peaks at
  both edges (the liner's curvature lost in the flat patch reappears at its edges, so the
  mean over a revolution stays ω² r_s), a bipolar tangential pulse, a little lateral
  deflection. The patch length follows the dynamic tire load;
* road-induced vibration: the unsprung-mass acceleration of the quarter car driven by the
  road height under the tire (the same height field the camera renders, averaged over the
  patch length: the tire envelops the road), plus tread vibration that grows with speed
  and roughness;
* sensor noise, then the ADXL375's output filter and ±200 g clipping (``full_scale_g``).
  Quantisation to 49 mg/LSB happens where counts are made (``sovkit.sim.fakes.tire.to_counts``).

The wheel turns at ω = v (1 + κ) / R_e, integrated sample by sample (so the tire is a wheel
encoder with the faults of a real one): longitudinal slip κ = ``slip_per_accel`` · a (driven
and braked wheel, |κ| ≤ 5 %), and a rolling radius R_e = R_e0 (1 + ``radius_speed`` · v²) −
``radius_load`` · ΔF / k_t (centrifugal growth; the dynamic load ΔF of the quarter car
deflects the tire), bounded to ±3 % of R_e0. The road under the patch is always at the true
distance s: slip and radius change what the sensor's rotation says, not where the tire is.
``mount: knuckle`` is a sensor that does not turn (on the wheel carrier): gravity, the
quarter car's wheel acceleration, vehicle acceleration and noise, no centripetal term, no patch.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy import signal

from sovkit.drivers.tire.adxl375 import FULL_SCALE_G, G0
from sovkit.sim.scenario import Scenario, Tire
from sovkit.sim.world.road import RoadSurface
from sovkit.sim.world.route import DX, ISO_GD, seeded_rng, segment_gd
from sovkit.sim.world.vehicle import QuarterCar, SpeedProfile

FloatArray = npt.NDArray[np.float64]
EDGE = 0.12  # width of the edge peaks, in patch half-lengths
STEP = 0.1  # sharpness of the patch boundary, in patch half-lengths
TANGENTIAL = 1.2  # tangential pulse height, in units of the centripetal baseline
LATERAL = 0.05  # lateral deflection in the patch, same units
BLOCK_S = 0.2  # synthesis block (s)
SETTLE_S = 5.0  # synthesis starts this long before a late first request


class TireSignal:
    """Acceleration [n, 3] (m/s², radial/tangential/lateral) of one tire at scenario times."""

    def __init__(self, scenario: Scenario, tire: Tire, surface: RoadSurface, profile: SpeedProfile) -> None:
        self.scenario = scenario
        self.tire = tire
        self.surface = surface
        self.profile = profile
        wheel = scenario.geometry.wheels[tire.wheel]
        self.wheel_x, self.wheel_y = wheel.x, wheel.y
        v = scenario.vehicle
        self.r_e, self.r_s, self.patch = v.wheel_radius, v.liner_radius, v.patch_length
        self.fs = tire.synth_rate
        self.block = round(BLOCK_S * self.fs)
        taps = 2 * round(2.0 * self.fs / tire.bandwidth_hz) + 1
        self.fir = signal.firwin(taps, tire.bandwidth_hz, fs=self.fs)
        self.half = taps // 2
        in_band = 1.0 / float(np.sqrt(np.sum(self.fir**2)))  # white at fs -> this rms after the filter
        self.noise_scale = tire.noise_g * G0 * in_band
        self.tread_scale = tire.tread_noise_g * G0 * in_band
        self.qc = QuarterCar(v, self.fs)
        self.phase0 = np.radians(tire.phase_deg)
        self.salt = scenario.tires.index(tire) if tire in scenario.tires else 0
        self.gd = np.array([segment_gd(s) for s in scenario.route])
        self._next_block: int | None = None
        self._raw = np.zeros((0, 3))
        self._flt = np.zeros((0, 3))
        self._flt_first = 0  # synth index of _flt[0]
        self._theta_end: float | None = None  # wheel angle after the last synthesised sample
        self._theta = np.zeros(0)  # wheel angle at the synth indices of _flt
        self._theta_raw = np.zeros(0)  # wheel angle at the synth indices of _raw
        self.full_scale = tire.full_scale_g * G0

    def wheel_angle(self, t: npt.ArrayLike) -> FloatArray:
        """Sensor angle θ from the bottom of the wheel (rad, unwrapped) at scenario time t.

        Inside what was synthesised: the integrated angle (with slip and radius changes);
        elsewhere the no-slip angle φ0 + s / R_e0.
        """
        u = np.asarray(t, dtype=np.float64) * self.fs
        rolled = np.asarray(self.phase0 + self.profile.distance(t) / self.r_e, dtype=np.float64)
        if not len(self._theta):
            return rolled
        j = u - self._flt_first
        inside = (j >= 0) & (j <= len(self._theta) - 1)
        out = np.where(inside, np.interp(j, np.arange(len(self._theta)), self._theta), rolled)
        return np.asarray(out, dtype=np.float64)

    def _angle(self, s: FloatArray, v: FloatArray, a: FloatArray, force: FloatArray) -> FloatArray:
        """Integrated wheel angle of one block: ω = v (1 + κ) / R_e(v, load)."""
        veh = self.scenario.vehicle
        slip = np.clip(veh.slip_per_accel * a, -0.05, 0.05)
        radius = self.r_e * (1 + veh.radius_speed * v**2) - veh.radius_load * force / veh.tire_rate
        radius = np.clip(radius, 0.97 * self.r_e, 1.03 * self.r_e)
        omega = v * (1 + slip) / radius
        if self._theta_end is None:
            self._theta_end = float(self.phase0 + s[0] / self.r_e - omega[0] / self.fs)
        theta = self._theta_end + np.cumsum(omega) / self.fs
        self._theta_end = float(theta[-1])
        return np.asarray(theta, dtype=np.float64)

    def wheel_hz(self, speed: float) -> float:
        """Revolutions per second at ``speed`` (m/s): v / (2π R_e)."""
        return speed / (2 * np.pi * self.r_e)

    # synthesis -----------------------------------------------------------------------

    def _road(self, x: FloatArray) -> FloatArray:
        """Road height under the patch: the profile at y_wheel averaged over the patch length."""
        half = self.patch / 2
        first = int(np.floor((x.min() - half) / DX)) - 2
        count = int(np.ceil((x.max() + half) / DX)) + 3 - first
        h = self.surface.track(first, count, self.wheel_y).astype(np.float64)
        grid = (first + np.arange(count)) * DX
        cum = np.concatenate([[0.0], np.cumsum(0.5 * (h[1:] + h[:-1]) * DX)])
        return np.asarray((np.interp(x + half, grid, cum) - np.interp(x - half, grid, cum)) / self.patch)

    def _raw_block(self, b: int) -> FloatArray:
        idx = b * self.block + np.arange(self.block)
        t = idx / self.fs
        s = self.profile.distance(t)
        v = self.profile.speed(t)
        a = self.profile.accel(t)
        x = s + self.wheel_x
        zu_acc, force = self.qc.step(self._road(x))
        theta = self._angle(s, v, a, force)
        self._theta_raw = np.concatenate([self._theta_raw, theta])
        length = self.patch * np.sqrt(np.clip(1.0 + force / self.qc.static_load, 0.2, 3.0))
        psi = np.angle(np.exp(1j * theta))  # wrapped to (-π, π]
        xi = psi / (length / 2 / self.r_e)
        inside = 0.5 * (np.tanh((xi + 1) / STEP) - np.tanh((xi - 1) / STEP))
        lead, trail = np.exp(-0.5 * ((xi + 1) / EDGE) ** 2), np.exp(-0.5 * ((xi - 1) / EDGE) ** 2)
        peaks = (lead + trail) / (EDGE * np.sqrt(2 * np.pi))
        cent = (v / self.r_e) ** 2 * self.r_s
        cos, sin = np.cos(theta), np.sin(theta)
        rng = seeded_rng(self.scenario.seed, 7, self.salt, b)
        gd = self.gd[self.surface.route.locate(x)[1]]
        tread = self.tread_scale * (v / 10.0) * np.sqrt(np.sqrt(gd / ISO_GD["A"]))
        tread = tread * (0.5 + 1.5 * inside)
        wn = rng.standard_normal((self.block, 3))
        out = np.empty((self.block, 3))
        out[:, 0] = cent * (1 - inside + peaks) + (G0 + zu_acc) * cos + a * sin
        out[:, 1] = cent * TANGENTIAL * (lead - trail) + (G0 + zu_acc) * sin - a * cos + a * self.r_s / self.r_e
        out[:, 2] = cent * LATERAL * inside
        out += tread[:, None] * wn * np.array([1.0, 0.7, 0.5]) + self.noise_scale * rng.standard_normal((self.block, 3))
        if self.tire.mount == "knuckle":  # not turning: radial = up, tangential = forward
            out[:, 0] = G0 + zu_acc
            out[:, 1] = a
            out[:, 2] = 0.0
            noise = self.noise_scale * rng.standard_normal((self.block, 3))
            out += tread[:, None] * wn * np.array([0.5, 0.3, 0.3]) + noise
        return out

    def _extend(self, b: int) -> None:
        self._raw = np.concatenate([self._raw, self._raw_block(b)])
        self._next_block = b + 1
        raw_first = (b + 1) * self.block - len(self._raw)
        valid = len(self._raw) - 2 * self.half
        if valid > 0:
            flt = np.stack([np.convolve(self._raw[:, c], self.fir, mode="valid") for c in range(3)], axis=1)
            limit = min(FULL_SCALE_G * G0, self.full_scale)  # the sensor saturates after its filter
            flt = np.clip(flt, -limit, limit)
            first = raw_first + self.half
            if len(self._flt) == 0:
                self._flt_first = first
            self._flt = np.concatenate([self._flt, flt])
            self._theta = np.concatenate([self._theta, self._theta_raw[self.half : self.half + len(flt)]])
            self._raw = self._raw[-2 * self.half :]
            self._theta_raw = self._theta_raw[-2 * self.half :]

    def accel(self, t: npt.ArrayLike) -> FloatArray:
        """Filtered acceleration [n, 3] (m/s²) at scenario times ``t`` (s); calls must not go back in time."""
        u = np.asarray(t, dtype=np.float64) * self.fs
        if len(u) == 0:
            return np.zeros((0, 3))
        i0 = np.floor(u).astype(np.int64)
        if self._next_block is None:
            start = min(float(u.min()), 0.0) if u.min() < SETTLE_S * self.fs else u.min() - SETTLE_S * self.fs
            self._next_block = int(np.floor((start - 2 * self.half) / self.block)) - 1
            self.qc = QuarterCar(self.scenario.vehicle, self.fs)
            self._theta_end = None
        while len(self._flt) == 0 or self._flt_first + len(self._flt) <= int(i0.max()) + 1:
            self._extend(self._next_block)
        j = i0 - self._flt_first
        if j.min() < 0:
            raise ValueError("TireSignal.accel: times went back before what was already discarded")
        f = (u - i0)[:, None]
        out = self._flt[j] * (1 - f) + self._flt[j + 1] * f
        keep = max(0, int(j.min()) - self.block)
        if keep > 4 * self.block:
            self._flt = self._flt[keep:]
            self._theta = self._theta[keep:]
            self._flt_first += keep
        return out
