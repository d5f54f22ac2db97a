"""Camera path: JPEG passthrough vs decode + re-encode (OpenCV), host encoding, CPU while recording.

Run: ``python benchmarks/bench_camera.py [--seconds 10]``. Frames are real road photos
(tests/data/camera) scaled to 1280x720 and 2208x1242 and encoded once as the camera's
MJPEG (q=90). Prints frames/s and CPU ms per frame (process CPU time, all threads) and the
ratios against OpenCV measured in the same run; nothing is asserted.
"""

from __future__ import annotations

import argparse
import io
import tempfile
import threading
import time
from collections.abc import Callable
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
from PIL import Image

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.recorder import Recorder
from sovkit.drivers.camera.codec import IMAGE_SCHEMA, CompressedImageCodec
from sovkit.drivers.camera.jpeg import YuyvJpegEncoder, rgb_to_yuyv
from sovkit.drivers.camera.stream import CameraRecords
from sovkit.drivers.camera.uvc import PacketReader
from sovkit.drivers.camera.zed import split_eyes
from sovkit.schemas.registry import encoder, header
from sovkit.tools.info import log_info

ROOT = Path(__file__).resolve().parents[1]
PHOTOS = sorted((ROOT / "tests" / "data" / "camera").glob("*.jpg"))
SIZES = [(1280, 720), (2208, 1242)]


def road_rgb(width: int, height: int, index: int) -> np.ndarray:
    with Image.open(PHOTOS[index % len(PHOTOS)]) as im:
        return np.asarray(im.convert("RGB").resize((width, height), Image.Resampling.LANCZOS))


def jpeg_of(rgb: np.ndarray, quality: int = 90) -> bytes:
    out = io.BytesIO()
    Image.fromarray(rgb).save(out, "JPEG", quality=quality)
    return out.getvalue()


def write_mjpeg(path: Path, frames: list[bytes], width: int, height: int) -> None:
    base_ms = time.monotonic_ns() // 1_000_000 - 5000  # stamps on CLOCK_MONOTONIC, like v4l2
    with av.open(str(path), "w") as out:
        stream = out.add_stream("mjpeg", rate=30)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuvj420p"
        for k, data in enumerate(frames):
            packet = av.Packet(data)
            packet.stream, packet.time_base = stream, Fraction(1, 1000)
            packet.pts = packet.dts = base_ms + round(k * 1000 / 30)
            out.mux(packet)


def timed(n: int, fn: Callable[[], int]) -> tuple[float, float]:
    """(frames/s, CPU ms per frame) of ``fn`` that processes ``n`` frames."""
    wall, cpu = time.perf_counter(), time.process_time()
    done = fn()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    assert done == n
    return n / wall, cpu / n * 1e3


def passthrough(path: Path, width: int, height: int) -> int:
    """The UVC path: demux packet -> bytes -> CameraRecords (CDR) records."""
    rec = CameraRecords("front", width, height, 30.0)
    reader = PacketReader(av.open(str(path)), period_ns=33_333_333, name="bench")
    n = 0
    with reader.container:
        for data, seq, stamp, log_ns in reader.packets(threading.Event()):
            n += len(rec.frame(data, seq, stamp, log_ns)) // 2
    return n


def reencode(path: Path, width: int, height: int) -> int:
    """Decode each camera JPEG and encode it again with OpenCV (the alternative to passthrough)."""
    rec = CameraRecords("front", width, height, 30.0)
    reader = PacketReader(av.open(str(path)), period_ns=33_333_333, name="bench")
    n = 0
    with reader.container:
        for data, seq, stamp, log_ns in reader.packets(threading.Event()):
            img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            _, enc = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, 90])
            n += len(rec.frame(enc.tobytes(), seq, stamp, log_ns)) // 2
    return n


def bench_passthrough(tmp: Path) -> None:
    print("\n1. MJPEG frames into records: passthrough vs decode + re-encode (cv2.imdecode + cv2.imencode q=90)")
    print(
        f"   {'size':<10} {'passthrough fps':>16} {'CPU ms/frame':>13} {'re-encode fps':>14} {'CPU ms/frame':>13}"
        f" {'fps ratio':>10} {'CPU ratio':>10}"
    )
    for w, h in SIZES:
        n = 300 if w < 2000 else 150
        frames = [jpeg_of(road_rgb(w, h, i)) for i in range(3)]
        path = tmp / f"cam_{w}.mkv"
        write_mjpeg(path, [frames[k % 3] for k in range(n)], w, h)
        passthrough(path, w, h)  # warm the page cache
        p_fps, p_cpu = timed(n, lambda p=path, w=w, h=h: passthrough(p, w, h))
        r_fps, r_cpu = timed(n, lambda p=path, w=w, h=h: reencode(p, w, h))
        kb = sum(len(f) for f in frames) / 3 / 1e3
        print(
            f"   {w}x{h:<5} {p_fps:>16.0f} {p_cpu:>13.3f} {r_fps:>14.1f} {r_cpu:>13.2f} {p_fps / r_fps:>9.0f}x"
            f" {r_cpu / p_cpu:>9.0f}x   ({kb:.0f} kB/frame)"
        )


def bench_host_encode() -> None:
    print(
        "\n2. Host JPEG encoding where the camera sends YUYV (UVC fallback, ZED eyes), vs OpenCV"
        " (cvtColor YUYV->BGR + imencode q=90)"
    )
    print(f"   {'what':<24} {'sovkit fps':>11} {'CPU ms':>8} {'OpenCV fps':>11} {'CPU ms':>8} {'CPU ratio':>10}")
    for w, h in SIZES:
        yuyv = rgb_to_yuyv(road_rgb(w, h, 0))
        enc = YuyvJpegEncoder(w, h, 90)
        n = 40 if w < 2000 else 15
        s_fps, s_cpu = timed(n, lambda e=enc, y=yuyv, n=n: sum(1 for _ in range(n) if e.encode(y)))

        def ocv(y: np.ndarray = yuyv, n: int = n) -> int:
            for _ in range(n):
                bgr = cv2.cvtColor(y, cv2.COLOR_YUV2BGR_YUYV)
                cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, 90])
            return n

        o_fps, o_cpu = timed(n, ocv)
        what = f"YUYV {w}x{h}"
        print(f"   {what:<24} {s_fps:>11.1f} {s_cpu:>8.2f} {o_fps:>11.1f} {o_cpu:>8.2f} {o_cpu / s_cpu:>9.2f}x")
    for w, h, fps in ((1280, 720, 30), (2208, 1242, 15)):
        sbs = rgb_to_yuyv(np.concatenate([road_rgb(w, h, 0), road_rgb(w, h, 1)], axis=1)).tobytes()
        enc = YuyvJpegEncoder(w, h, 90)
        n = 20 if w < 2000 else 8

        def zed(data: bytes = sbs, e: YuyvJpegEncoder = enc, n: int = n, w: int = w, h: int = h) -> int:
            for _ in range(n):
                eyes = split_eyes(data, w, h)
                e.encode(eyes["left"])
                e.encode(eyes["right"])
            return n

        z_fps, z_cpu = timed(n, zed)
        print(
            f"   {f'ZED split 2x{w}x{h}':<24} {z_fps:>11.1f} {z_cpu:>8.2f}   both eyes at {fps} fps:"
            f" {z_cpu * fps / 10:.0f}% of a core"
        )


def bench_cdr() -> None:
    data = jpeg_of(road_rgb(1280, 720, 0))
    codec = CompressedImageCodec("camera_front")
    generic = encoder(IMAGE_SCHEMA)
    n = 2000
    t = time.perf_counter()
    for i in range(n):
        codec.encode(i, data)
    fast = (time.perf_counter() - t) / n
    t = time.perf_counter()
    for i in range(n // 20):
        generic({"header": header(i, "camera_front"), "format": "jpeg", "data": data})
    slow = (time.perf_counter() - t) / (n // 20)
    print(
        f"\n3. CompressedImage CDR ({len(data) / 1e3:.0f} kB JPEG): fixed layout {fast * 1e6:.1f} µs,"
        f" mcap-ros2-support generic {slow * 1e6:.0f} µs -> {slow / fast:.0f}x"
    )


def bench_recording(tmp: Path, seconds: float) -> None:
    print(
        f"\n4. Recording 30 fps 1280x720 through the fake backend into MCAP for {seconds:g} s "
        "(CPU of the whole process: fake camera, driver, writer)"
    )
    folder = tmp / "frames"
    folder.mkdir()
    wide = [road_rgb(1600, 900, i) for i in range(3)]
    for i in range(90):  # 90 distinct frames (a moving crop), so zstd finds no repeated frames
        x, y = (i * 7) % 320, (i * 3) % 180
        (folder / f"f{i:03d}.jpg").write_bytes(jpeg_of(np.ascontiguousarray(wide[i % 3][y : y + 720, x : x + 1280])))
    for compression in ("zstd", "none"):
        rig = parse_rig(
            {
                "rig": "bench",
                "output": {"compression": compression},
                "devices": {"front": {"kind": "camera", "backend": "fake", "device": str(folder)}},
            }
        )
        out = tmp / f"rec_{compression}.mcap"
        cpu, wall = time.process_time(), time.perf_counter()
        result = Recorder(rig, out).run(seconds)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
        frames = result.devices["front"]["frames"]
        info = {t.topic: t for t in log_info(out).topics}["/camera/front/image/compressed"]
        print(
            f"   compression {compression:<5}: {frames} frames ({info.rate_hz:.2f} fps), "
            f"{out.stat().st_size / 1e6 / wall:.1f} MB/s, CPU {cpu / wall * 100:.1f}% of one core "
            f"= {cpu / frames * 1e3:.2f} ms/frame; cores left free: {2 - cpu / wall:.2f} of 2"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0, help="recording benchmark duration")
    args = parser.parse_args()
    print(f"sovkit camera benchmark (PyAV {av.__version__}, OpenCV {cv2.__version__}, numpy {np.__version__})")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        bench_passthrough(tmp)
        bench_host_encode()
        bench_cdr()
        bench_recording(tmp, args.seconds)


if __name__ == "__main__":
    main()
