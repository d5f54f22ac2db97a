"""Camera frames from the road height field: texture by road type and lighting, projection, real-time source."""

from __future__ import annotations

import io
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from PIL import Image
from scipy.ndimage import uniform_filter

from sovkit.sim.devices import CAMERA_PHASE
from sovkit.sim.fakes.camera import BUFFERS, SimFrameSource
from sovkit.sim.scenario import ROAD_TYPES, parse_scenario
from sovkit.sim.world.render import FrameRenderer
from sovkit.sim.world.road import RoadSurface
from sovkit.timebase import now_ns

W, H = 320, 180


def scenario(route: list[dict[str, Any]], **extra: Any) -> Any:
    data = {
        "scenario": "r",
        "route": route,
        "speed": [{"phase": "cruise", "duration": 5}],
        "camera": {"width": W, "height": H, "max_distance": 12.0},
        **extra,
    }
    return parse_scenario(data)


def decode(jpeg: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(jpeg)) as im:
        assert im.format == "JPEG" and im.size == (W, H)
        return np.asarray(im.convert("RGB"), dtype=np.float64)


def features(img: np.ndarray, first_row: int) -> np.ndarray:
    """Mean colour, luminance contrast and fine-texture energy of the road part of a frame."""
    road = img[first_row + 10 :, W // 4 : 3 * W // 4]
    gray = road.mean(axis=2)
    lap = np.abs(4 * gray[1:-1, 1:-1] - gray[:-2, 1:-1] - gray[2:, 1:-1] - gray[1:-1, :-2] - gray[1:-1, 2:])
    return np.array([*road.reshape(-1, 3).mean(axis=0), gray.std(), lap.mean()])


def test_texture_statistics_differ_by_road_type_and_lighting() -> None:
    """Four frames of each road type by day and by night: nearest-centroid tells all twelve classes apart."""
    seg = 32.0
    route = [{"road": r, "length": seg} for r in ROAD_TYPES]
    sc = scenario(route, camera={"width": W, "height": H, "max_distance": 12.0, "lane_markings": False})
    renderer = FrameRenderer(sc, RoadSurface(sc, cache=6), W, H)
    feats: dict[tuple[str, str], list[np.ndarray]] = {}
    for i, road in enumerate(ROAD_TYPES):
        for light in ("day", "night"):
            for s in i * seg + np.array([1.0, 5.0, 9.0, 13.0]):
                img = decode(renderer.jpeg(renderer.render(s, light)))
                feats.setdefault((road, light), []).append(features(img, renderer.first_row))
    keys = list(feats)
    allf = np.array([f for k in keys for f in feats[k]])
    scale = allf.std(axis=0)
    correct = 0
    for k in keys:  # leave-one-out nearest centroid
        for j, f in enumerate(feats[k]):
            cents = {
                kk: np.mean([g for jj, g in enumerate(v) if not (kk == k and jj == j)], axis=0)
                for kk, v in feats.items()
            }
            best = min(cents, key=lambda kk: float(np.sum(((cents[kk] - f) / scale) ** 2)))
            correct += best == k
    assert correct >= 0.95 * len(allf), f"{correct} of {len(allf)} frames classified right"
    mean = {k: np.mean(v, axis=0) for k, v in feats.items()}
    for road in ROAD_TYPES:
        assert mean[(road, "night")][:3].mean() < 0.6 * mean[(road, "day")][:3].mean()
    assert mean[("gravel", "day")][4] > 1.5 * mean[("asphalt", "day")][4]  # rough roads look rough
    assert mean[("gravel", "night")][4] > mean[("gravel", "day")][4]  # grazing headlights bring out relief


def test_projection_puts_a_pothole_where_the_camera_sees_it() -> None:
    """A dark pothole 5 m ahead of the camera, in the right wheel track: found at that row and column."""
    pothole = [{"kind": "pothole", "at": 60.0, "y": -0.78, "depth": 0.05, "length": 0.5, "width": 0.5}]
    cam = {"width": W, "height": H, "max_distance": 20.0, "lane_markings": False}
    sc = scenario([{"road": "asphalt", "length": 200}], events=pothole, camera=cam)
    plain = scenario([{"road": "asphalt", "length": 200}], camera=cam)  # same seed: the same road without it
    mount = sc.geometry.cameras["front"]
    renderer = FrameRenderer(sc, RoadSurface(sc), W, H)
    s_ref = 60.0 - mount.x - 5.0
    img = decode(renderer.jpeg(renderer.render(s_ref, "day"))).mean(axis=2)
    other = FrameRenderer(plain, RoadSurface(plain), W, H)
    ref = decode(other.jpeg(other.render(s_ref, "day"))).mean(axis=2)
    fx = (W / 2) / np.tan(np.radians(sc.camera.hfov_deg) / 2)
    pitch = np.radians(mount.pitch_deg)
    yd = (np.arange(H) + 0.5 - H / 2)[:, None] / fx
    xr = (np.arange(W) + 0.5 - W / 2)[None, :] / fx
    lateral = -xr * renderer.row_distance[:, None] / (np.cos(pitch) - yd * np.sin(pitch))  # left positive
    on_road = np.isfinite(lateral) & (np.abs(lateral) < 1.6) & (renderer.row_distance[:, None] > 0)
    diff = np.where(on_road, uniform_filter(ref - img, 5), 0.0)
    row, col = np.unravel_index(np.argmax(diff), diff.shape)
    assert diff[row, col] > 20
    assert renderer.row_distance[row] == pytest.approx(5.0, abs=0.3)
    assert lateral[row, col] == pytest.approx(-0.78, abs=0.15)  # the right wheel's track
    assert renderer.row_distance[-1] == pytest.approx(0.6, abs=0.1)  # the paper's near end of the view


def test_nearest_fallback_matches_bilinear() -> None:
    """Without OpenCV the renderer gathers nearest texels; the picture is the same road."""
    pytest.importorskip("cv2")
    sc = scenario([{"road": "brick", "length": 200}])
    surface = RoadSurface(sc)
    a = FrameRenderer(sc, surface, W, H, bilinear=True)
    b = FrameRenderer(sc, surface, W, H, bilinear=False)
    for light in ("day", "night"):
        fa = decode(a.jpeg(a.render(30.0, light))).mean(axis=2)
        fb = decode(b.jpeg(b.render(30.0, light))).mean(axis=2)
        assert abs(fa.mean() - fb.mean()) < 3.0
        assert np.corrcoef(fa[a.first_row :].ravel(), fb[a.first_row :].ravel())[0, 1] > 0.8


def gravel_source(tmp_path: Path, fps: float, *, seed: int, speed: float = 8.0, accel: float = 2.0,
                  **top: Any) -> SimFrameSource:  # fmt: skip
    """A 160x90 simulated camera on 500 m of gravel, accelerating to ``speed`` m/s, then cruising."""
    data = {
        "scenario": "cam",
        "seed": seed,
        **top,
        "route": [{"road": "gravel", "length": 500}],
        "speed": [{"phase": "accelerate", "to": speed, "accel": accel}, {"phase": "cruise", "duration": 60}],
    }
    path = tmp_path / "scenario.yaml"
    path.write_text(yaml.safe_dump(data))
    return SimFrameSource(str(path), 160, 90, fps, None)


@pytest.mark.realtime
def test_sim_frame_source_follows_the_pinned_t0(tmp_path: Path) -> None:
    t0 = now_ns() - 2_000_000_000  # the drive started 2 s ago
    src = gravel_source(tmp_path, 20.0, seed=2, t0_ns=t0)  # the fake camera's own start would be ignored
    period = 1e9 / 20.0
    frames = []
    for (jpeg, true_ns), _ in zip(src, range(6), strict=False):
        frames.append(true_ns)
        assert jpeg[:2] == b"\xff\xd8" and Image.open(io.BytesIO(jpeg)).size == (160, 90)
        time.sleep(max(0.0, (true_ns - now_ns()) / 1e9))
    k = (np.array(frames) - t0) / period - CAMERA_PHASE
    assert np.allclose(k, np.round(k), atol=1e-6)  # on the grid of `sov simulate`'s camera
    assert k[0] >= 2.0 * 20 - 1  # starts now, not at scenario t = 0
    assert np.all(np.diff(np.round(k)) >= 1)
    time.sleep(0.5)  # a consumer 10 periods behind: the queue of BUFFERS frames keeps the latest
    before = src.skipped
    _, late = next(src)
    assert src.skipped > before and (BUFFERS - 1) * period <= now_ns() - late < BUFFERS * period
    queued = [next(src)[1] for _ in range(BUFFERS - 1)]  # the rest of the queue, none lost
    assert np.allclose(np.diff([late, *queued]), period, atol=1)
    src.close()


def test_sim_frame_source_loses_nothing_to_a_stall_shorter_than_its_queue(tmp_path: Path) -> None:
    src = gravel_source(tmp_path, 10.0, seed=3)
    period = 1e9 / 10.0
    stamps = [next(src)[1]]
    time.sleep(max(0.0, (stamps[0] - now_ns()) / 1e9) + (BUFFERS - 1.5) * period / 1e9)  # a 2.5-frame stall
    stamps += [next(src)[1] for _ in range(BUFFERS)]
    src.close()
    assert src.skipped == 0  # skipping to the latest exposure would have lost 2
    assert np.allclose(np.diff(stamps), period, atol=1)


def _texture_threads() -> set[int]:
    return {t.ident or 0 for t in threading.enumerate() if t.name == "sov-sim-camera-prefetch" and t.is_alive()}


def test_close_waits_for_the_texture_thread(tmp_path: Path) -> None:
    """A daemon thread still inside scipy's C++ FFT when the interpreter exits aborts the process
    ("terminate called without an active exception", exit -6: `sov record` of the fake rig, once in a
    loaded stress pass, after its log was finished; a script closing the source while its thread builds
    textures aborted 1 in 15 runs), so close() returns only when the thread has ended."""
    before = _texture_threads()
    src = gravel_source(tmp_path, 10.0, seed=4, speed=30.0, accel=5.0)
    next(src)  # starts the exposure clock and the texture thread
    assert _texture_threads() - before
    src.close()
    assert not _texture_threads() - before
