"""How fast `sov simulate` writes a drive at the paper's rates, on one core.

Default: the packaged default scenario, repeated to a 10-minute drive, tire 500 Hz, GNSS 20 Hz,
camera 30 fps at 1280x720. Prints simulated drive seconds per wall second, where the time goes
(tire model and framing, NMEA, rendering + JPEG, truth, decoding + writing), and, measured in the
same run, the renderer against OpenCV's ``warpPerspective`` (the usual way to draw a ground plane
through a homography) and JPEG encoding against Pillow's own encoder on the same frames.

    python benchmarks/bench_simulate.py [--duration 600] [--width 1280 --height 720] [--keep out.mcap]
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np


def bench_renderer(scenario: object, width: int, height: int, frames: int = 120) -> dict[str, float]:
    """ms per frame: our inverse-perspective render, cv2.warpPerspective of the same strip, JPEG."""
    import cv2

    from sovkit.sim.world.render import FrameRenderer
    from sovkit.sim.world.road import RoadSurface
    from sovkit.sim.world.route import DX

    surface = RoadSurface(scenario)  # type: ignore[arg-type]
    r = FrameRenderer(scenario, surface, width, height)  # type: ignore[arg-type]
    s = np.linspace(20.0, 20.0 + frames * 0.4, frames)  # 12 m/s at 30 fps
    for x in s[:: max(1, frames // 10)]:  # build every texture the timed loop needs
        r.render(float(x), "day")
    t = time.perf_counter()
    for x in s:
        r.render(float(x), "day")
    ours = (time.perf_counter() - t) / frames * 1e3
    frame = r.render(float(s[0]), "day")
    t = time.perf_counter()
    for _ in range(frames // 4):
        r.jpeg(frame)
    jpeg = (time.perf_counter() - t) / (frames // 4) * 1e3
    # the same ground through one homography: a 40 m x 10.24 m strip of level-0 texels to the image
    strip = r._strips(int(np.floor((s[0] + r.x_cam) / 16.0)), "day")[0]
    src = strip.view(np.uint8).reshape(-1, 512, 4)[: round(40 / DX)]
    mount = scenario.geometry.cameras[scenario.camera.name]  # type: ignore[attr-defined]
    fx = (width / 2) / np.tan(np.radians(scenario.camera.hfov_deg) / 2)  # type: ignore[attr-defined]
    pitch = np.radians(mount.pitch_deg)
    k = np.array([[fx, 0, width / 2], [0, fx, height / 2], [0, 0, 1.0]])
    rot = np.array([[0, -1, 0], [-np.sin(pitch), 0, -np.cos(pitch)], [np.cos(pitch), 0, -np.sin(pitch)]])
    # texel (col, row) -> ground (X = row*DX, Y = 5.12 - col*DX, Z = -h) -> camera
    ground = np.array([[0, DX, 0], [-DX, 0, 5.12], [0, 0, -mount.height]])
    homography = k @ rot @ ground
    out = np.empty((height, width, 4), np.uint8)
    t = time.perf_counter()
    for _ in range(frames):
        cv2.warpPerspective(src, homography, (width, height), dst=out, flags=cv2.INTER_LINEAR)
    warp = (time.perf_counter() - t) / frames * 1e3
    return {"render_ms": ours, "warp_ms": warp, "jpeg_ms": jpeg}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--duration", type=float, default=600.0, help="seconds of drive (default 600)")
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=720)
    parser.add_argument("--keep", help="keep the log at this path (default: a temporary file, deleted)")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core, all threads
    try:
        import cv2

        cv2.setNumThreads(1)  # one core
    except ImportError:
        print("OpenCV missing: nearest-texel rendering, no warpPerspective comparison")
    from sovkit.sim.scenario import load_scenario
    from sovkit.sim.simulate import Simulation

    scenario, text = load_scenario(None)
    scenario = replace(scenario, camera=replace(scenario.camera, width=args.width, height=args.height))
    tmp = tempfile.TemporaryDirectory(prefix="sov-bench-")
    out = Path(args.keep) if args.keep else Path(tmp.name) / "drive.mcap"
    cpu0 = time.process_time()
    sim = Simulation(scenario, out, scenario_text=text, duration=args.duration)
    result = sim.run()
    cpu = time.process_time() - cpu0
    size = out.stat().st_size / 1e6
    tire = scenario.tires[0]
    print(
        f"scenario {scenario.scenario!r}: {args.duration:.0f} s drive, tire {tire.rate:.0f} Hz, "
        f"GNSS {scenario.gnss.rate:.0f} Hz, camera {scenario.camera.fps:.0f} fps at {args.width}x{args.height}"
    )
    ten_min = 600 * result.wall_seconds / result.drive_seconds / 60
    print(
        f"wall {result.wall_seconds:.1f} s (CPU {cpu:.1f} s): {result.drive_seconds / result.wall_seconds:.2f} "
        f"drive s per wall s; a 10-minute drive takes {ten_min:.1f} min"
    )
    print(
        f"wrote {result.messages} messages, {size:.0f} MB ({size / result.wall_seconds:.1f} MB/s): "
        f"{result.frames} frames, {result.tire_samples} tire samples, {result.epochs} GNSS epochs; "
        f"{sim.surface.tiles_made} road tiles"
    )
    staged = sum(result.timings.values())
    for name, seconds in sorted(result.timings.items(), key=lambda kv: -kv[1]):
        print(f"  {name:<14} {seconds:7.1f} s  {100 * seconds / result.wall_seconds:5.1f} %")
    rest = result.wall_seconds - staged
    print(
        f"  {'decode+write':<14} {rest:7.1f} s  {100 * rest / result.wall_seconds:5.1f} %  "
        "(protocols, CDR, MCAP chunks, zstd)"
    )
    r = bench_renderer(scenario, args.width, args.height)
    print(
        f"renderer: {r['render_ms']:.2f} ms/frame (mip bands, bilinear) vs cv2.warpPerspective "
        f"{r['warp_ms']:.2f} ms/frame (one homography, no mipmaps): {r['render_ms'] / r['warp_ms']:.2f}x; "
        f"JPEG (Pillow) {r['jpeg_ms']:.2f} ms/frame"
    )
    frames_s = result.timings.get("camera", 0.0) / max(result.frames, 1) * 1e3
    print(f"camera stage in the drive: {frames_s:.2f} ms/frame including new road tiles and textures")
    if not args.keep:
        tmp.cleanup()
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else "?"
    print(f"(pinned to {cores} core; OpenCV on one thread)")


if __name__ == "__main__":
    main()
