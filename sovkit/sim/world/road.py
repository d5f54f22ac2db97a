"""The road: one 2D height field (and surface colour) per route, from ISO 8608 spectra.

ISO 8608 gives the displacement PSD of a road profile as Gd(n) = Gd(n0) (n/n0)^-2 with
n0 = 0.1 cycles/m, and the class means Gd(n0) = 16, 64, ..., 262144 e-6 m³ for A..H. The
field is made of two random parts with that spectrum, scaled per segment by sqrt(Gd(n0)):

* below ``N_SPLIT`` (0.25 cycles/m, wavelengths over 4 m) a 1D profile along the road,
  the same across the lane (long undulations);
* above it an isotropic 2D field whose section along any line x has exactly the 1D
  spectrum (each kx row of the 2D spectrum is normalised so), up to the grid's Nyquist
  frequency (25 cycles/m at 2 cm texels) so the camera sees the fine relief.

Both are generated as periodic FFT fields twice a tile long and cross-faded with sin/cos
windows (w1² + w2² = 1 keeps the variance), so the road is seamless and unbounded: tile i
is computed on demand from seeds (scenario seed, tile index) and cached. Road-type
features (joints, bricks, stones, ruts) and potholes/bumps are added on top
(:mod:`sovkit.sim.world.features`). The tire feels the same field the camera renders.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.fft

from sovkit.sim.scenario import Scenario
from sovkit.sim.world.features import SurfaceFeatures
from sovkit.sim.world.route import DX, GD_UNIT, NX, NY, TILE_LEN, WIDTH, Route, iso_psd, seeded_rng

FloatArray = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]

N_MIN = 0.01  # lowest road frequency generated (cycles/m)
N_SPLIT = 0.25  # 1D below, 2D above
LOW_TILE = 512.0  # m, tiles of the 1D long-wave part


@dataclass(frozen=True)
class RoadTile:
    """Rows x0 + i*DX (i < NX) by columns y_j = -WIDTH/2 + (j + 0.5) DX."""

    index: int
    x0: float
    height: F32  # [NX, NY] m
    albedo: F32  # [NX, NY, 3] linear reflectance 0..1
    segment: npt.NDArray[np.int64]  # [NX] global segment index under each row


def _section_filter(nx: int, ny: int, n_lo: float, n_hi: float) -> FloatArray:
    """|A|² of a unit 2D field: each kx row sums to the 1D ISO spectrum (Gd = GD_UNIT)."""
    kx = np.abs(np.fft.fftfreq(nx, DX))[:, None]
    ky = np.fft.fftfreq(ny, DX)[None, :]
    k2 = kx**2 + ky**2
    with np.errstate(divide="ignore"):
        shape = np.where((k2 > 0) & (k2 <= (0.5 / DX) ** 2), k2**-1.5, 0.0)
    row = shape.sum(axis=1, keepdims=True)
    band = (kx >= n_lo) & (kx < n_hi) & (row > 0)
    s1 = iso_psd(np.maximum(kx, 1e-9), GD_UNIT) / (nx * DX)  # S1(|kx|) Δn
    return np.where(band, s1 * shape / np.where(row > 0, row, 1.0), 0.0)


class UnitField:
    """Unit-class random fields: 2D relief + 2D mottle above N_SPLIT and a 1D profile below."""

    def __init__(self, seed: int, cache: int = 4) -> None:
        self.seed = seed
        nx2 = 2 * NX
        amp2 = _section_filter(nx2, NY, N_SPLIT, 0.5 / DX + 1.0)
        self._amp2 = (np.sqrt(amp2 / 2.0) * nx2 * NY).astype(np.float32)  # ifft2 divides by nx*ny
        self.std2 = float(np.sqrt(amp2.sum() / 2.0))
        n_low = round(2 * LOW_TILE / DX)
        freq = np.abs(np.fft.fftfreq(n_low, DX))
        band = (freq >= N_MIN) & (freq < N_SPLIT)
        self._amp1 = np.where(band, np.sqrt(iso_psd(np.maximum(freq, 1e-9), GD_UNIT) / (n_low * DX)), 0.0) * n_low
        self._raw2: OrderedDict[int, npt.NDArray[np.complex64]] = OrderedDict()
        self._raw1: OrderedDict[int, FloatArray] = OrderedDict()
        self._cache = cache
        k = np.arange(NX)
        self._w = (np.cos(np.pi * k / (2 * NX)), np.sin(np.pi * k / (2 * NX)))
        kl = np.arange(round(LOW_TILE / DX))
        self._wl = (np.cos(np.pi * kl / (2 * len(kl))), np.sin(np.pi * kl / (2 * len(kl))))

    def _raw_2d(self, j: int) -> npt.NDArray[np.complex64]:
        raw = self._raw2.get(j)
        if raw is None:
            rng = seeded_rng(self.seed, 2, j)
            shape = self._amp2.shape
            z = np.empty(shape, dtype=np.complex64)
            z.real = rng.standard_normal(shape, dtype=np.float32)
            z.imag = rng.standard_normal(shape, dtype=np.float32)
            z *= self._amp2
            raw = scipy.fft.ifft2(z, overwrite_x=True)
            self._raw2[j] = raw
            while len(self._raw2) > self._cache:
                self._raw2.popitem(last=False)
        else:
            self._raw2.move_to_end(j)
        return raw

    def _raw_1d(self, j: int) -> FloatArray:
        raw = self._raw1.get(j)
        if raw is None:
            rng = seeded_rng(self.seed, 1, j)
            n = len(self._amp1)
            z = rng.standard_normal(n) + 1j * rng.standard_normal(n)
            raw = np.fft.ifft(z * self._amp1 / np.sqrt(2.0)).real
            self._raw1[j] = raw
            while len(self._raw1) > self._cache:
                self._raw1.popitem(last=False)
        else:
            self._raw1.move_to_end(j)
        return raw

    def tile(self, i: int) -> tuple[F32, F32]:
        """(relief [NX, NY], mottle [NX, NY]) of tile i; relief in m for Gd = GD_UNIT."""
        wc, ws = self._w
        a, b = self._raw_2d(i - 1)[NX:], self._raw_2d(i)[:NX]
        field = wc[:, None] * a + ws[:, None] * b
        relief = field.real.astype(np.float32)
        mottle = (field.imag / self.std2).astype(np.float32)
        relief += self.low(i)[:, None]
        return relief, mottle

    def low(self, i: int) -> F32:
        """The 1D long-wave part [NX] under tile i."""
        per = round(LOW_TILE / TILE_LEN)
        m, r = divmod(i, per)
        rows = slice(r * NX, (r + 1) * NX)
        n_half = round(LOW_TILE / DX)
        wc, ws = self._wl
        a = self._raw_1d(m - 1)[n_half:][rows]
        b = self._raw_1d(m)[:n_half][rows]
        return (wc[rows] * a + ws[rows] * b).astype(np.float32)


class RoadSurface:
    """The whole road of a scenario, tile by tile (cached), plus profiles along a track."""

    def __init__(self, scenario: Scenario, cache: int = 10) -> None:
        self.scenario = scenario
        self.route = Route(scenario)
        self.unit = UnitField(scenario.seed)
        self.features = SurfaceFeatures(scenario, self.route)
        self.y = (-WIDTH / 2 + (np.arange(NY) + 0.5) * DX).astype(np.float64)
        self._tiles: OrderedDict[int, RoadTile] = OrderedDict()
        self._cache = cache
        self._lock = threading.Lock()  # the cache (a prefetch thread may fill it)
        self._making = threading.Lock()  # one tile generated at a time
        self.tiles_made = 0

    def tile(self, i: int) -> RoadTile:
        """Tile ``i`` covering [i*TILE_LEN, (i+1)*TILE_LEN) (thread-safe)."""
        with self._lock:
            tile = self._tiles.get(i)
            if tile is not None:
                self._tiles.move_to_end(i)
                return tile
        with self._making:
            with self._lock:
                tile = self._tiles.get(i)  # made by another thread meanwhile
            if tile is not None:
                return tile
            x = i * TILE_LEN + np.arange(NX, dtype=np.float64) * DX
            relief, mottle = self.unit.tile(i)
            height, albedo, seg = self.features.compose(i, x, self.y, relief, mottle)
            tile = RoadTile(i, i * TILE_LEN, height, albedo, seg)
        with self._lock:
            self._tiles[i] = tile
            self.tiles_made += 1
            while len(self._tiles) > self._cache:
                self._tiles.popitem(last=False)
        return tile

    def prefetch(self, x: float, ahead: int = 2) -> None:
        """Make the tiles from the one under ``x`` to ``ahead`` tiles further (for a background thread)."""
        first = int(np.floor(x / TILE_LEN))
        for i in range(first, first + ahead + 1):
            self.tile(i)

    def track(self, first: int, count: int, y: float) -> F32:
        """Heights at x = (first + m) * DX, m < count, along the line y (linear across)."""
        pos = (y + WIDTH / 2) / DX - 0.5
        j = int(np.clip(np.floor(pos), 0, NY - 2))
        f = np.float32(np.clip(pos - j, 0.0, 1.0))
        out = np.empty(count, dtype=np.float32)
        m = 0
        while m < count:
            row = first + m
            i, r = divmod(row, NX)
            take = min(NX - r, count - m)
            h = self.tile(i).height[r : r + take]
            out[m : m + take] = h[:, j] * (1 - f) + h[:, j + 1] * f
            m += take
        return out
