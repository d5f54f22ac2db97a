"""Camera frames rendered from the road's height field: inverse perspective, slope shading.

The camera pose is fixed on the vehicle, so the ground point behind every pixel is computed
once (pinhole camera at the rig's height and pitch, ground plane z = 0). Each row of the
image sees the road at one distance ahead; rows are grouped into bands by their footprint,
and each band reads a mip level of the road texture (box-filtered, so the far field does not
alias). A frame is then one integer add and one gather per pixel from a strip of packed
RGBX texels that follows the car, plus JPEG encoding: no per-pixel Python.

Texels are shaded from the height field's slope (the same field the tire rolls over): by
day a sun from behind-left plus sky light, by night the car's low beams, whose grazing
light makes relief stand out and whose fall-off with distance is a fixed per-pixel gain.
Limits (documented in docs/simulator.md): relief is shading only (no parallax or
occlusion), the body does not pitch, the road is drawn straight (curvature only in GNSS).
"""

from __future__ import annotations

import io
import threading
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image

from sovkit.errors import SovError
from sovkit.sim.scenario import Scenario
from sovkit.sim.world.features import HALF_WIDTH
from sovkit.sim.world.road import RoadSurface
from sovkit.sim.world.route import DX, NY, TILE_LEN, WIDTH

U8 = npt.NDArray[np.uint8]
SUN = np.array([-0.5 * np.cos(np.radians(35)), 0.866 * np.cos(np.radians(35)), np.sin(np.radians(35))])
HEADLIGHT_ELEV = np.radians(8.0)  # nominal light direction of the low beams on the road
EXPOSURE = {"day": 1.5, "night": 1.0}
SKY = {"day": ((172, 200, 232), (92, 140, 208)), "night": ((10, 11, 16), (3, 3, 6))}
HAZE = {"day": (168, 172, 178), "night": (4, 4, 5)}
LEVELS = 6  # mip levels 0..5: 2 cm .. 64 cm texels
PHASES = 4  # sub-texel offsets with their own remap tables

cv2: Any
try:  # OpenCV samples bilinearly in C; without it, nearest texels (numpy gather)
    import cv2
except ImportError:  # pragma: no cover - opencv is in the sim and dev extras
    cv2 = None


@dataclass(frozen=True)
class Band:
    """Image rows [r0, r1) that read mip ``level``.

    ``base`` (nearest sampling) is the texel index at shift 0; ``maps`` (bilinear, OpenCV)
    are fixed-point remap tables for ``PHASES`` sub-texel offsets, relative to strip row
    ``row0`` + the frame's integer shift.
    """

    r0: int
    r1: int
    level: int
    base: npt.NDArray[np.int64]  # [(r1 - r0) * width]
    row0: int
    maps: list[tuple[Any, Any]]


def shade(height: npt.NDArray[np.float32], albedo: npt.NDArray[np.float32], lighting: str) -> npt.NDArray[np.float32]:
    """Linear radiance [NX, NY, 3] of a tile: albedo times the slope shading of ``lighting``."""
    gx, gy = np.gradient(height.astype(np.float32), DX)
    norm = 1.0 / np.sqrt(1.0 + gx * gx + gy * gy)
    if lighting == "day":
        ndotl = (-gx * SUN[0] - gy * SUN[1] + SUN[2]) * norm
        light = 0.35 + 0.65 * np.maximum(ndotl, 0.0) / SUN[2]
    else:
        c, s = np.cos(HEADLIGHT_ELEV), np.sin(HEADLIGHT_ELEV)
        light = 0.1 + 0.9 * np.maximum(gx * c + s, 0.0) * norm / s
    return np.asarray(albedo * (light * EXPOSURE[lighting])[..., None], dtype=np.float32)


def pack_levels(radiance: npt.NDArray[np.float32]) -> list[npt.NDArray[np.uint32]]:
    """Mip pyramid (box filter, linear light) of RGBX texels with gamma 2, [NX >> k, NY >> k] uint32."""
    out = []
    lvl = radiance
    for k in range(LEVELS):
        if k:
            n, m = lvl.shape[0] // 2, lvl.shape[1] // 2
            lvl = lvl.reshape(n, 2, m, 2, 3).mean(axis=(1, 3), dtype=np.float32)
        rgbx = np.full((*lvl.shape[:2], 4), 255, dtype=np.uint8)
        rgbx[..., :3] = np.sqrt(np.minimum(lvl, 1.0)) * 255.0 + 0.5
        out.append(rgbx.view(np.uint32)[..., 0])
    return out


class FrameRenderer:
    """Render RGBX frames (and JPEGs) of the road ahead at reference distance s."""

    def __init__(
        self, scenario: Scenario, surface: RoadSurface, width: int, height: int, *, bilinear: bool | None = None
    ) -> None:
        cam = scenario.camera
        self.bilinear = cv2 is not None if bilinear is None else bilinear
        if self.bilinear and cv2 is None:
            raise SovError("bilinear rendering needs OpenCV: pip install 'sovkit[sim]'")
        mount = scenario.geometry.cameras[cam.name]
        self.surface = surface
        self.width, self.height = width, height
        self.x_cam = mount.x
        self.quality = cam.jpeg_quality
        self.max_distance = cam.max_distance
        fx = (width / 2) / np.tan(np.radians(cam.hfov_deg) / 2)
        pitch = np.radians(mount.pitch_deg)
        yd = (np.arange(height) + 0.5 - height / 2) / fx  # per row (down positive)
        xr = (np.arange(width) + 0.5 - width / 2) / fx  # per column (right positive)
        denom = yd * np.cos(pitch) + np.sin(pitch)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(denom > 1e-9, mount.height / denom, np.inf)
            dist = t * (np.cos(pitch) - yd * np.sin(pitch))  # forward ground distance per row
        self.row_distance = dist
        ground = np.isfinite(dist) & (dist > 0) & (dist <= cam.max_distance)
        self.first_row = int(np.argmax(ground)) if ground.any() else height
        self.near = float(dist[-1]) if ground.any() else 0.0
        lateral = -t[:, None] * xr[None, :] + mount.y  # left positive
        self.bands = self._bands(dist, lateral, fx)
        self.gain = self._headlights(dist, lateral, mount.height)
        noise = np.random.default_rng(scenario.seed).normal(0, 3.0, (4, height - self.first_row, width, 4))
        noise[..., 3] = 0
        self.noise = noise.astype(np.int16)  # night sensor noise, 4 frames used in turn
        self._frames = 0
        self._buffers = {k: self._background(k) for k in ("day", "night")}
        self._textures: OrderedDict[tuple[int, str], list[npt.NDArray[np.uint32]]] = OrderedDict()
        self._lock = threading.Lock()  # the texture cache (see prefetch)
        self._strip: dict[str, tuple[int, list[npt.NDArray[np.uint32]]]] = {}
        self.tiles_span = int(np.ceil((cam.max_distance - self.near) / TILE_LEN)) + 2

    # setup ---------------------------------------------------------------------------

    def _bands(self, dist: npt.NDArray[np.float64], lateral: npt.NDArray[np.float64], fx: float) -> list[Band]:
        rows = np.arange(self.first_row, self.height)
        if len(rows) == 0:
            return []
        d = dist[rows]
        step = np.abs(np.gradient(d)) if len(d) > 1 else np.full(1, DX)
        across = d / fx
        level = np.clip(np.floor(np.log2(np.sqrt(step * across) / DX + 1e-12) + 0.5), 0, LEVELS - 1).astype(int)
        level = np.minimum.accumulate(level)  # rows run far to near: never coarser nearer
        a = HALF_WIDTH + 1.0
        span = WIDTH / 2 - DX - a
        lat = lateral[rows]
        mag = np.abs(lat)
        lat = np.where(mag > a + span, np.sign(lat) * (a + np.mod(mag - a, span)), lat)
        bands = []
        start = 0
        for i in range(1, len(rows) + 1):
            if i == len(rows) or level[i] != level[start]:
                k = int(level[start])
                dxk, nyk = DX * (1 << k), NY >> k
                sl = slice(start, i)
                r = np.floor(d[sl] / dxk).astype(np.int64)[:, None]
                c = np.clip(np.floor((lat[sl] + WIDTH / 2) / dxk), 0, nyk - 1).astype(np.int64)
                row0, maps = self._maps(d[sl], lat[sl], k) if self.bilinear else (0, [])
                bands.append(Band(int(rows[start]), int(rows[i - 1]) + 1, k, (r * nyk + c).ravel(), row0, maps))
                start = i
        return bands

    @staticmethod
    def _maps(d: npt.NDArray[np.float64], lat: npt.NDArray[np.float64], k: int) -> tuple[int, list[tuple[Any, Any]]]:
        """Remap tables of one band: texel coordinates, level-k rows centred on their box."""
        dxk = DX * (1 << k)
        centre = (1 - 2.0**-k) / 2
        rows = d / dxk - centre
        row0 = int(np.floor(rows.min())) - 1
        map_x = ((lat + WIDTH / 2) / dxk - 0.5).astype(np.float32)
        maps = []
        for p in range(PHASES):
            map_y = np.broadcast_to((rows - row0 + p / PHASES)[:, None], map_x.shape).astype(np.float32)
            maps.append(cv2.convertMaps(map_x, map_y, cv2.CV_16SC2))
        return row0, maps

    def _headlights(self, dist: npt.NDArray[np.float64], lateral: npt.NDArray[np.float64], cam_h: float) -> U8:
        """Per-pixel gain (x128, RGBX) of the low beams, gamma-encoded, for the ground rows."""
        rows = slice(self.first_row, self.height)
        x = dist[rows, None] + self.x_cam - 2.1  # ahead of the lamps
        e = np.zeros((self.height - self.first_row, self.width))
        for y_lamp in (-0.65, 0.65):
            dy = lateral[rows] - y_lamp
            d2 = x**2 + dy**2 + 0.7**2
            below = np.degrees(np.arctan2(0.7, np.sqrt(x**2 + dy**2)))
            side = np.degrees(np.arctan2(np.abs(dy), np.maximum(x, 0.1)))
            beam = (0.05 + np.exp(-(((below - 2.0) / 4.0) ** 2))) * np.exp(-((side / 22.0) ** 2))
            e += np.where(x > 0, beam * (0.7 / np.sqrt(d2)) / d2, 0.0)
        ref = 1.2 / 36.0  # ~ the lit road at 5 m
        gain = np.sqrt(np.clip(e / ref, 0.0, 3.5)) + 0.06  # gamma 2, like the texels
        g4 = np.empty((*gain.shape, 4), dtype=np.uint8)
        g4[...] = np.minimum(gain * 128, 255).astype(np.uint8)[..., None]
        g4[..., 3] = 128
        return g4

    def _background(self, lighting: str) -> U8:
        buf = np.zeros((self.height, self.width, 4), dtype=np.uint8)
        buf[..., 3] = 255
        horizon, top = (np.array(c, dtype=np.float64) for c in SKY[lighting])
        sky_rows = max(self.first_row, 1)
        f = np.linspace(1.0, 0.0, sky_rows)[:, None]
        buf[:sky_rows, :, :3] = (top * f + horizon * (1 - f)).astype(np.uint8)[:, None, :]
        ground = np.isfinite(self.row_distance) & (self.row_distance > 0)
        haze_rows = ground & (np.arange(self.height) < self.first_row)
        buf[haze_rows, :, :3] = np.array(HAZE[lighting], dtype=np.uint8)
        return buf

    # textures ------------------------------------------------------------------------

    def _levels(self, i: int, lighting: str) -> list[npt.NDArray[np.uint32]]:
        key = (i, lighting)
        with self._lock:
            levels = self._textures.get(key)
            if levels is not None:
                self._textures.move_to_end(key)
                return levels
        tile = self.surface.tile(i)
        levels = pack_levels(shade(tile.height, tile.albedo, lighting))
        with self._lock:
            self._textures[key] = levels
            while len(self._textures) > 2 * self.tiles_span + 4:
                self._textures.popitem(last=False)
        return levels

    def prefetch(self, s_ref: float, lighting: str) -> None:
        """Build the textures a frame at ``s_ref`` will read (call from a background thread)."""
        first = int(np.floor((s_ref + self.x_cam + self.near - DX) / TILE_LEN))
        for i in range(first, first + self.tiles_span):
            self._levels(i, lighting)

    def _strips(self, first_tile: int, lighting: str) -> list[npt.NDArray[np.uint32]]:
        have = self._strip.get(lighting)
        if have is None or have[0] != first_tile:
            tiles = [self._levels(first_tile + m, lighting) for m in range(self.tiles_span)]
            strips = [np.concatenate([t[k] for t in tiles]).ravel() for k in range(LEVELS)]
            self._strip[lighting] = (first_tile, strips)
            return strips
        return have[1]

    # frames --------------------------------------------------------------------------

    def render(self, s_ref: float, lighting: str) -> U8:
        """RGBX frame [H, W, 4] of the road seen with the reference point at distance ``s_ref``."""
        out = self._buffers[lighting]
        if not self.bands:
            return out
        x_near = s_ref + self.x_cam
        first_tile = int(np.floor((x_near + self.near - DX) / TILE_LEN))
        strips = self._strips(first_tile, lighting)
        origin = first_tile * TILE_LEN
        out32 = out.view(np.uint32)[..., 0]
        for band in self.bands:
            k = band.level
            nyk = NY >> k
            q = (x_near - origin) / (DX * (1 << k))
            shift = int(np.floor(q))
            if self.bilinear:
                p = round((q - shift) * PHASES)
                shift, p = (shift + 1, 0) if p == PHASES else (shift, p)
                start = (shift + band.row0) * nyk
                src = strips[k][max(start, 0) :].view(np.uint8).reshape(-1, nyk, 4)
                m1, m2 = band.maps[p]
                cv2.remap(src, m1, m2, cv2.INTER_LINEAR, dst=out[band.r0 : band.r1], borderMode=cv2.BORDER_REPLICATE)
            else:
                idx = band.base + shift * nyk
                np.take(strips[k], idx, out=out32[band.r0 : band.r1].reshape(-1), mode="clip")
        if lighting == "night":
            ground = out[self.first_row :]
            noise = self.noise[self._frames % 4]
            if cv2 is not None:
                cv2.multiply(ground, self.gain, dst=ground, scale=1 / 128)
                cv2.add(ground, noise, dst=ground, dtype=cv2.CV_8U)
            else:
                lit = (ground.astype(np.int32) * self.gain) // 128 + noise
                ground[...] = np.clip(lit, 0, 255).astype(np.uint8)
        self._frames += 1
        return out

    def jpeg(self, frame: U8) -> bytes:
        """JPEG of an RGBX frame."""
        image = Image.frombuffer("RGBX", (self.width, self.height), frame, "raw", "RGBX", 0, 1)
        buf = io.BytesIO()
        image.save(buf, format="JPEG", quality=self.quality)
        return buf.getvalue()
