"""What makes each road type look and feel like itself, on top of its ISO 8608 relief.

Per road type: a base colour with mottle and speckle, and its structures: cement slab
joints with faulting, brick running bond with mortar joints and uneven bricks, gravel and
dirt stones, muddy ruts in the wheel tracks, edge lines on paved roads. Joints are
box-filtered analytically (the fraction of each texel they cover), so 8 mm joints on a
2 cm grid neither alias in the image nor vanish from the tire's profile. Potholes and
bumps (from the scenario, plus random potholes per segment) are added last. Every random
choice is seeded by (scenario seed, segment or tile index), so any tile can be rebuilt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.ndimage import gaussian_filter

from sovkit.sim.scenario import ROAD_TYPES, Event, Scenario
from sovkit.sim.world.route import DX, GD_UNIT, NX, NY, SEAM, TILE_LEN, Route, class_gd, seeded_rng, segment_gd

F32 = npt.NDArray[np.float32]
FloatArray = npt.NDArray[np.float64]
HALF_WIDTH = 2.0  # m: carriageway half width; beyond it the verge
BASE = {  # linear reflectance of each surface
    "asphalt": (0.17, 0.17, 0.18),
    "cement": (0.56, 0.55, 0.52),
    "brick": (0.46, 0.23, 0.16),
    "dirt": (0.40, 0.30, 0.20),
    "gravel": (0.50, 0.47, 0.42),
    "muddy": (0.27, 0.20, 0.13),
}
TEXTURE = {  # (mottle, speckle) contrast
    "asphalt": (0.10, 0.16),
    "cement": (0.06, 0.05),
    "brick": (0.05, 0.06),
    "dirt": (0.18, 0.10),
    "gravel": (0.08, 0.14),
    "muddy": (0.25, 0.06),
}
STONES = {"gravel": (80.0, 0.012, 0.006, 0.02), "dirt": (4.0, 0.01, 0.004, 0.01)}  # /m², σ, h min/max
VERGE = (0.15, 0.22, 0.07)
VERGE_GD = class_gd("E")


def coverage(u: npt.ArrayLike, period: float, width: float, offset: float = 0.0) -> FloatArray:
    """Fraction of each texel [u - DX/2, u + DX/2) covered by joints at offset + m*period."""

    def cum(v: FloatArray) -> FloatArray:
        w = v - offset + width / 2
        return np.asarray(np.floor(w / period) * width + np.clip(np.mod(w, period), 0.0, width), dtype=np.float64)

    u = np.asarray(u, dtype=np.float64)
    return np.asarray((cum(u + DX / 2) - cum(u - DX / 2)) / DX, dtype=np.float64)


def hash01(a: npt.ArrayLike, b: npt.ArrayLike, salt: int) -> FloatArray:
    """A repeatable pseudo-random number in [0, 1) per integer pair (a, b)."""
    a64 = np.asarray(a, dtype=np.int64).astype(np.uint64)
    b64 = np.asarray(b, dtype=np.int64).astype(np.uint64)
    h = a64 * np.uint64(0x9E3779B97F4A7C15) ^ (b64 + np.uint64(salt & 0xFFFFFFFF)) * np.uint64(0xBF58476D1CE4E5B9)
    h ^= h >> np.uint64(31)
    h *= np.uint64(0x94D049BB133111EB)
    h ^= h >> np.uint64(29)
    return np.asarray((h >> np.uint64(40)).astype(np.float64) / float(1 << 24), dtype=np.float64)


@dataclass(frozen=True)
class Pothole:
    """An elliptic pothole (or, with ``bump``, a hump across the road)."""

    x: float
    y: float
    depth: float
    length: float
    width: float
    bump: bool = False


class SurfaceFeatures:
    """Compose a tile's height and colour from the unit fields and the segments it crosses."""

    def __init__(self, scenario: Scenario, route: Route) -> None:
        self.scenario = scenario
        self.route = route
        self.seed = scenario.seed
        first = scenario.tires[0].wheel if scenario.tires else "fr"
        self.track_y = scenario.geometry.wheels[first].y if first in scenario.geometry.wheels else -0.78
        self.markings = scenario.camera.lane_markings

    # the whole tile ------------------------------------------------------------------

    def compose(
        self, i: int, x: FloatArray, y: FloatArray, relief: F32, mottle: F32
    ) -> tuple[F32, F32, npt.NDArray[np.int64]]:
        """Height [NX, NY] (m), albedo [NX, NY, 3] and the segment index of each row."""
        route = self.route
        seg_of_row = route.locate(x)[0]
        k_lo = int(route.locate(x[0] - 2 * SEAM)[0])
        k_hi = int(route.locate(x[-1] + 2 * SEAM)[0])
        tau = SEAM / 2
        weights = {}
        for k in range(k_lo, k_hi + 1):
            a, b = route.bounds(k)
            weights[k] = 0.5 * (np.tanh((x - a) / tau) - np.tanh((x - b) / tau))
        total = sum(weights.values())
        speckle = seeded_rng(self.seed, 3, i).standard_normal((NX, NY), dtype=np.float32)
        height = np.zeros((NX, NY), dtype=np.float32)
        albedo = np.zeros((NX, NY, 3), dtype=np.float32)
        amp = np.zeros(NX)
        for k, w_raw in weights.items():
            w = w_raw / total
            rows = np.nonzero(w > 1e-4)[0]
            if len(rows) == 0:
                continue
            r = slice(int(rows[0]), int(rows[-1]) + 1)
            seg = route.segment(k)
            amp[r] += w[r] * np.sqrt(segment_gd(seg) / GD_UNIT)
            dh, alb = self._surface(seg.road, k, i, rows=r, x=x[r], y=y, noise=(mottle[r], speckle[r]))
            if w[r].min() > 0.9999:  # the whole tile on one segment: no cross-fade
                height[r] += dh
                albedo[r] += alb
            else:
                wr = w[r].astype(np.float32)
                height[r] += wr[:, None] * dh
                albedo[r] += wr[:, None, None] * alb
        height += amp.astype(np.float32)[:, None] * relief
        verge = np.clip((np.abs(y) - HALF_WIDTH) / 0.15 + 0.5, 0.0, 1.0).astype(np.float32)
        cols = np.nonzero(verge > 0)[0]  # only the verge columns change
        v = verge[cols][None, :]
        v_alb = np.asarray(VERGE, dtype=np.float32) * (1 + 0.3 * mottle[:, cols] + 0.35 * speckle[:, cols])[..., None]
        albedo[:, cols] = albedo[:, cols] * (1 - v[..., None]) + v_alb * v[..., None]
        height[:, cols] = height[:, cols] * (1 - v) + np.float32(np.sqrt(VERGE_GD / GD_UNIT)) * relief[:, cols] * v
        for hole in self._potholes(x[0], x[-1], k_lo, k_hi):
            self._stamp(hole, x, y, height, albedo)
        np.clip(albedo, 0.0, 1.0, out=albedo)
        return height, albedo, seg_of_row

    # one road type -------------------------------------------------------------------

    def _surface(
        self, road: str, k: int, i: int, *, rows: slice, x: FloatArray, y: FloatArray, noise: tuple[F32, F32]
    ) -> tuple[F32, F32]:
        """Height offset [r, NY] and albedo [r, NY, 3] of one road type over rows ``rows``."""
        mottle, speckle = noise
        m, sp = TEXTURE[road]
        shade = 1.0 + np.float32(m) * mottle + np.float32(sp) * speckle
        alb = shade[..., None] * np.asarray(BASE[road], dtype=np.float32)
        dh = np.zeros((len(x), len(y)), dtype=np.float32)
        xx, yy = x[:, None], y[None, :]
        if road == "cement":
            slab_x, slab_y = np.floor(xx / 4.5), np.floor(yy / 4.0)
            c = (1 - (1 - coverage(xx, 4.5, 0.012)) * (1 - coverage(yy, 4.0, 0.01))).astype(np.float32)
            fault = ((hash01(slab_x, slab_y, self.seed + 11) - 0.5) * 0.003).astype(np.float32)
            tone = (0.93 + 0.14 * hash01(slab_x, slab_y, self.seed + 12)).astype(np.float32)
            dh = (1 - c) * fault - c * np.float32(0.006)
            alb = alb * ((1 - c) * tone)[..., None] + c[..., None] * np.float32(0.22)
        elif road == "brick":
            row = np.floor(xx / 0.1)
            odd = np.mod(row, 2) == 1  # odd rows of bricks are shifted by half a brick
            col = np.where(odd, np.floor((yy + 0.1) / 0.2), np.floor(yy / 0.2))
            cy = np.where(odd, coverage(yy + 0.1, 0.2, 0.008), coverage(yy, 0.2, 0.008))
            c = (1 - (1 - coverage(xx, 0.1, 0.008)) * (1 - cy)).astype(np.float32)
            lift = ((hash01(row, col, self.seed + 21) - 0.5) * 0.003).astype(np.float32)
            tone = (0.8 + 0.4 * hash01(row, col, self.seed + 22)).astype(np.float32)
            dh = (1 - c) * lift - c * np.float32(0.005)
            mortar = np.array([0.50, 0.47, 0.43], dtype=np.float32)
            alb = alb * ((1 - c) * tone)[..., None] + c[..., None] * mortar
        elif road == "muddy":
            rng = seeded_rng(self.seed, 5, k)
            ph, fr = rng.uniform(0, 2 * np.pi, 3), rng.uniform(0.05, 0.4, 3)
            vary = 1 + 0.35 * np.sin(2 * np.pi * fr[None, :] * xx + ph[None, :]).mean(axis=1)
            rut = np.exp(-0.5 * ((np.abs(yy) - abs(self.track_y)) / 0.14) ** 2)
            dh = (-0.035 * vary[:, None] * rut).astype(np.float32)
            alb = alb * (1 - 0.3 * rut).astype(np.float32)[..., None]
        if road in STONES:
            stones = self._stones(road, i)[rows]
            dh = dh + stones
            alb = alb + (stones * np.float32(0.6 / STONES[road][3]))[..., None] * np.array(
                [0.12, 0.12, 0.11], dtype=np.float32
            )
        if self.markings and road in ("asphalt", "cement"):
            c = coverage(np.abs(y), 100.0, 0.12, HALF_WIDTH - 0.14).astype(np.float32)
            cols = np.nonzero(c > 0)[0]
            cc = c[cols][None, :]
            dh[:, cols] += np.float32(0.0015) * cc
            white = np.array([0.80, 0.80, 0.78], dtype=np.float32)
            alb[:, cols] = alb[:, cols] * (1 - cc[..., None]) + cc[..., None] * white
        return dh, alb

    def _stones(self, road: str, i: int) -> F32:
        """Stones of tile i (seamless: neighbour tiles' stones near the edges count too)."""
        density, sigma, h_lo, h_hi = STONES[road]
        pad = int(np.ceil(4 * sigma / DX)) + 1
        grid = np.zeros((NX + 2 * pad, NY))
        salt = ROAD_TYPES.index(road)
        area = TILE_LEN * 2 * (HALF_WIDTH + 0.2)
        for j in (i - 1, i, i + 1):
            rng = seeded_rng(self.seed, 4, j, salt)
            n = rng.poisson(density * area)
            px = (j - i) * NX + rng.uniform(0, NX, n) + pad
            py = (rng.uniform(-HALF_WIDTH - 0.2, HALF_WIDTH + 0.2, n) + NY * DX / 2) / DX - 0.5
            h = rng.uniform(h_lo, h_hi, n) * 2 * np.pi * (sigma / DX) ** 2
            keep = (px >= 0) & (px < NX + 2 * pad - 1) & (py >= 0) & (py < NY - 1)
            px, py, h = px[keep], py[keep], h[keep]
            ix, iy = px.astype(np.int64), py.astype(np.int64)
            fx, fy = px - ix, py - iy
            corners = ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy))
            for dx_, dy_, wt in corners:
                np.add.at(grid, (ix + dx_, iy + dy_), h * wt)
        return np.asarray(gaussian_filter(grid, sigma / DX, mode="constant")[pad : pad + NX], dtype=np.float32)

    # potholes and bumps --------------------------------------------------------------

    def _potholes(self, x_lo: float, x_hi: float, k_lo: int, k_hi: int) -> list[Pothole]:
        out: list[Pothole] = []
        lap_len = self.route.length
        for lap in range(int(np.floor(x_lo / lap_len)) - 1, int(np.floor(x_hi / lap_len)) + 2):
            out.extend(self._event(e, lap * lap_len) for e in self.scenario.events)
        for k in range(k_lo, k_hi + 1):
            seg = self.route.segment(k)
            if seg.potholes_per_km <= 0:
                continue
            a, b = self.route.bounds(k)
            rng = seeded_rng(self.seed, 6, k)
            n = rng.poisson(seg.potholes_per_km * seg.length / 1000.0)
            for _ in range(n):
                in_track = rng.random() < 0.5
                y = self.track_y if in_track else rng.uniform(-HALF_WIDTH + 0.4, HALF_WIDTH - 0.4)
                depth, length, width = rng.uniform(0.02, 0.06), rng.uniform(0.3, 0.9), rng.uniform(0.3, 1.0)
                out.append(Pothole(rng.uniform(a + 1.0, b - 1.0), y, depth, length, width))
        return [p for p in out if p.x + p.length > x_lo - 1.0 and p.x - p.length < x_hi + 1.0]

    @staticmethod
    def _event(e: Event, offset: float) -> Pothole:
        if e.kind == "bump":
            return Pothole(e.at + offset, 0.0, e.height, e.length, 2 * HALF_WIDTH, bump=True)
        return Pothole(e.at + offset, e.y, e.depth, e.length, e.width)

    @staticmethod
    def _stamp(p: Pothole, x: FloatArray, y: FloatArray, height: F32, albedo: F32) -> None:
        r0 = int(np.searchsorted(x, p.x - p.length / 2 - DX))
        r1 = int(np.searchsorted(x, p.x + p.length / 2 + DX))
        if r1 <= r0:
            return
        xs = x[r0:r1, None]
        if p.bump:
            u = np.clip((xs - (p.x - p.length / 2)) / p.length, 0.0, 1.0)
            across = np.clip((HALF_WIDTH + 0.1 - np.abs(y[None, :])) / 0.2, 0.0, 1.0)
            dh = p.depth * np.sin(np.pi * u) ** 2 * across
            tint = 1 + 0.35 * (dh / p.depth)
        else:
            rr = np.sqrt(((xs - p.x) / (p.length / 2)) ** 2 + ((y[None, :] - p.y) / (p.width / 2)) ** 2)
            inside = np.clip((1 - rr) / 0.25, 0.0, 1.0)
            dh = -p.depth * inside
            tint = 1 - 0.45 * inside
        height[r0:r1] += dh.astype(np.float32)
        albedo[r0:r1] *= tint.astype(np.float32)[..., None]
