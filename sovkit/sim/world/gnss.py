"""The GNSS side of the ground truth: the route in a local ENU frame, WGS84, RTK noise, quality.

The route is laid out from the scenario's origin and initial course: each segment is a
straight line or a circular arc (``turn_deg``), so positions are exact at any distance
(no integration). Laps continue from where the last one ended. ENU -> WGS84 goes through
ECEF with the WGS84 ellipsoid (Bowring's iteration, sub-millimetre).

Receiver errors are first-order Gauss-Markov processes per fix mode (RTK fixed ~1.2 cm
horizontal with a 5 s correlation time, float ~0.25 m / 30 s, single ~1.2 m / 60 s), all
three running all the time so a change of fix mode switches error level without a
discontinuity in the truth; speed has white noise per mode, course follows the noisy
velocity. Epochs are on the receiver's UTC grid (multiples of the period) and numbered
from the first epoch at or after scenario t = 0, so any process (simulator or a real-time
fake) gets the same noise for the same epoch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import signal

from sovkit.sim.scenario import Origin, Scenario
from sovkit.sim.world.nmea import GnssEpoch
from sovkit.sim.world.route import Route, seeded_rng
from sovkit.sim.world.vehicle import SpeedProfile

FloatArray = npt.NDArray[np.float64]
WGS84_A = 6378137.0
WGS84_F = 1 / 298.257223563
WGS84_E2 = WGS84_F * (2 - WGS84_F)
FIX_QUALITY = {"rtk-fixed": 4, "rtk-float": 5, "single": 1, "none": 0}
# per GGA quality: horizontal σ, vertical σ (m), speed σ (m/s), correlation time (s), satellites, HDOP
RECEIVER = {
    4: (0.012, 0.02, 0.02, 5.0, 24, 0.6),
    5: (0.25, 0.4, 0.04, 30.0, 18, 0.9),
    1: (1.2, 2.5, 0.08, 60.0, 12, 1.3),
}
NOISE_BLOCK = 4096  # epochs of white noise per seed


def enu_to_wgs84(
    origin: Origin, east: npt.ArrayLike, north: npt.ArrayLike, up: npt.ArrayLike
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Latitude, longitude (degrees) and ellipsoidal height (m) of ENU offsets from ``origin``."""
    lat0, lon0 = np.radians(origin.lat), np.radians(origin.lon)
    sl, cl, so, co = np.sin(lat0), np.cos(lat0), np.sin(lon0), np.cos(lon0)
    n0 = WGS84_A / np.sqrt(1 - WGS84_E2 * sl**2)
    x0, y0, z0 = (n0 + origin.alt) * cl * co, (n0 + origin.alt) * cl * so, (n0 * (1 - WGS84_E2) + origin.alt) * sl
    e, n, u = (np.asarray(v, dtype=np.float64) for v in (east, north, up))
    x = x0 - so * e - sl * co * n + cl * co * u
    y = y0 + co * e - sl * so * n + cl * so * u
    z = z0 + cl * n + sl * u
    return ecef_to_wgs84(x, y, z)


def ecef_to_wgs84(x: FloatArray, y: FloatArray, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ECEF (m) -> latitude, longitude (degrees), height (m); converges to < 1 µm in 4 steps."""
    lon = np.arctan2(y, x)
    p = np.hypot(x, y)
    lat = np.arctan2(z, p * (1 - WGS84_E2))
    for _ in range(5):
        n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(lat) ** 2)
        h = p / np.cos(lat) - n
        lat = np.arctan2(z, p * (1 - WGS84_E2 * n / (n + h)))
    n = WGS84_A / np.sqrt(1 - WGS84_E2 * np.sin(lat) ** 2)
    h = p / np.cos(lat) - n
    return np.asarray(np.degrees(lat)), np.asarray(np.degrees(lon)), np.asarray(h)


class RoutePath:
    """Pose (east, north, heading) of the path at distance s; heading = math angle from east."""

    def __init__(self, scenario: Scenario) -> None:
        self.route = Route(scenario)
        self.phi0 = np.radians(90.0 - scenario.gnss.heading_deg)
        self.kappa = np.array([np.radians(s.turn_deg) / s.length for s in scenario.route])
        z, phi = complex(0.0), float(self.phi0)
        starts: list[complex] = []
        phis: list[float] = []
        for seg, k in zip(scenario.route, self.kappa, strict=True):
            starts.append(z)
            phis.append(phi)
            z = z + complex(self._arc(phi, k, seg.length))
            phi += float(k) * seg.length
        self.seg_z, self.seg_phi = np.array(starts), np.array(phis)
        self.lap_z, self.lap_dphi = z, phi - self.phi0  # one lap moves the start by this

    @staticmethod
    def _arc(phi: npt.ArrayLike, kappa: npt.ArrayLike, u: npt.ArrayLike) -> npt.NDArray[np.complex128]:
        phi, kappa, u = (np.asarray(v, dtype=np.float64) for v in (phi, kappa, u))
        small = np.abs(kappa * u) < 1e-9
        k = np.where(small, 1.0, kappa)
        curved = (np.exp(1j * (phi + k * u)) - np.exp(1j * phi)) / (1j * k)
        return np.asarray(np.where(small, u * np.exp(1j * phi), curved), dtype=np.complex128)

    def pose(self, s: npt.ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """East, north (m) and heading (rad, counter-clockwise from east) at distance s."""
        s = np.asarray(s, dtype=np.float64)
        _, j, u = self.route.locate(s)
        lap = np.floor(s / self.route.length)
        local = self.seg_z[j] + self._arc(self.seg_phi[j], self.kappa[j], u)
        rot = np.exp(1j * lap * self.lap_dphi)
        q = np.exp(1j * self.lap_dphi)
        shift = lap * self.lap_z if abs(self.lap_dphi) < 1e-12 else self.lap_z * (1 - rot) / (1 - q)
        z = shift + rot * local
        heading = self.seg_phi[j] + self.kappa[j] * u + lap * self.lap_dphi
        return z.real, z.imag, heading


@dataclass(frozen=True)
class GnssTruth:
    """True antenna state at some times (arrays)."""

    east: FloatArray
    north: FloatArray
    up: FloatArray
    lat: FloatArray
    lon: FloatArray
    alt: FloatArray
    speed: FloatArray
    course_deg: FloatArray


class GnssTrajectory:
    """True antenna positions and what an RTK receiver reports, epoch by epoch."""

    def __init__(self, scenario: Scenario, profile: SpeedProfile, t0_ns: int) -> None:
        self.scenario = scenario
        self.profile = profile
        self.path = RoutePath(scenario)
        self.origin = scenario.gnss.origin
        ant = scenario.geometry.gnss_antenna
        self.lever = complex(ant.x, ant.y)
        self.period_ns = round(1e9 / scenario.gnss.rate)
        self.t0_ns = t0_ns
        self.k_origin = -(-t0_ns // self.period_ns)  # first epoch at/after scenario t = 0
        self._noise = np.zeros((0, 3, 4))  # [epoch, mode, (east, north, up, speed)]
        self._last_course: float | None = None

    def truth(self, t: npt.ArrayLike) -> GnssTruth:
        """The antenna's true state at scenario times ``t`` (s)."""
        s = self.profile.distance(t)
        e, n, heading = self.path.pose(s)
        z = e + 1j * n + self.lever * np.exp(1j * heading)
        up = np.zeros_like(s)
        lat, lon, alt = enu_to_wgs84(self.origin, z.real, z.imag, up)
        course = np.mod(90.0 - np.degrees(heading), 360.0)
        return GnssTruth(z.real, z.imag, up, lat, lon, alt, self.profile.speed(t), course)

    def fix_mode(self, t: float) -> str:
        """The fix mode the scenario commands at scenario time ``t``."""
        for q in self.scenario.gnss.quality:
            if q.start <= t < q.end:
                return q.fix
        return "rtk-fixed"

    def epoch_utc(self, k: int) -> int:
        """UTC (= host realtime) ns of epoch ``k`` (0 = the first at/after scenario t = 0)."""
        return (self.k_origin + k) * self.period_ns

    def _errors(self, k: int) -> npt.NDArray[np.float64]:
        """[3 modes, 4] errors of epoch k, from AR(1) processes seeded per block of epochs."""
        while len(self._noise) <= k:
            b = len(self._noise) // NOISE_BLOCK
            white = seeded_rng(self.scenario.seed, 8, b).standard_normal((NOISE_BLOCK, 3, 4))
            dt = self.period_ns / 1e9
            block = np.empty_like(white)
            for m, q in enumerate((4, 5, 1)):
                sh, sv, ss, tau = RECEIVER[q][:4]
                a = np.exp(-dt / tau)
                prev = self._noise[-1, m, :3] if len(self._noise) else white[0, m, :3] * np.array([sh, sh, sv])
                w = white[:, m, :3] * np.array([sh, sh, sv]) * np.sqrt(1 - a * a)
                y, _ = signal.lfilter([1.0], [1.0, -a], w, axis=0, zi=(a * prev)[None, :])
                block[:, m, :3] = y
                block[:, m, 3] = white[:, m, 3] * ss
            self._noise = np.concatenate([self._noise, block])
        return np.asarray(self._noise[k], dtype=np.float64)

    def epoch(self, k: int) -> tuple[GnssEpoch, GnssTruth]:
        """What the receiver reports for epoch k (k >= 0), and the truth at that epoch."""
        if k < 0:
            raise ValueError("epochs are numbered from 0 (the first after scenario t = 0)")
        utc = self.epoch_utc(k)
        t = (utc - self.t0_ns) / 1e9
        tr = self.truth(np.array([t]))
        quality = FIX_QUALITY[self.fix_mode(t)]
        speed_true, course_true = float(tr.speed[0]), float(tr.course_deg[0])
        if quality == 0:
            return GnssEpoch(utc, 0.0, 0.0, 0.0, 0.0, 0.0, 0, satellites=5, hdop=99.9), tr
        sh, sv, _, _, sats, hdop = RECEIVER[quality]
        err = self._errors(k)[(4, 5, 1).index(quality)]
        lat, lon, alt = enu_to_wgs84(self.origin, tr.east + err[0], tr.north + err[1], tr.up + err[2])
        speed = max(0.0, speed_true + float(err[3]))
        if speed_true > 0.1:
            course = (course_true + np.degrees(float(err[3]) / max(speed_true, 0.3))) % 360.0
            self._last_course = course
        else:  # standing: receivers hold the last course
            course = self._last_course if self._last_course is not None else course_true
        age = 1.0 if quality in (4, 5) else None
        epoch = GnssEpoch(
            utc,
            float(lat[0]),
            float(lon[0]),
            float(alt[0]),
            speed,
            course,
            quality,
            satellites=sats,
            hdop=hdop,
            std_lat_m=sh,
            std_lon_m=sh,
            std_alt_m=sv,
            age_s=age,
        )
        return epoch, tr
