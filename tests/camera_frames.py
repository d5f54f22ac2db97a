"""Camera test material: real road photos as camera-sized JPEG frames, MJPEG files, rigs."""

from __future__ import annotations

import io
import struct
from fractions import Fraction
from functools import cache
from pathlib import Path
from typing import Any

import av
import numpy as np
from PIL import Image

DATA = Path(__file__).parent / "data" / "camera"
PHOTOS = sorted(DATA.glob("*.jpg"))


@cache
def road_rgb(width: int, height: int, index: int = 0) -> np.ndarray:
    """A road photo scaled (and centre-cropped) to width x height, RGB uint8."""
    with Image.open(PHOTOS[index % len(PHOTOS)]) as im:
        scale = max(width / im.width, height / im.height)
        big = im.convert("RGB").resize((round(im.width * scale + 0.5), round(im.height * scale + 0.5)))
        left, top = (big.width - width) // 2, (big.height - height) // 2
        return np.asarray(big.crop((left, top, left + width, top + height)))


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    out = io.BytesIO()
    Image.fromarray(rgb).save(out, "JPEG", quality=quality)
    return out.getvalue()


def with_comment(jpeg: bytes, text: str) -> bytes:
    """Insert a COM segment after SOI: a distinct, valid JPEG without re-encoding."""
    body = text.encode()
    return jpeg[:2] + b"\xff\xfe" + struct.pack(">H", len(body) + 2) + body + jpeg[2:]


def camera_frames(n: int, width: int = 1280, height: int = 720) -> list[bytes]:
    """``n`` distinct camera JPEGs (three real photos, each frame tagged with its number)."""
    bases = [encode_jpeg(road_rgb(width, height, i)) for i in range(min(3, n))]
    return [with_comment(bases[k % len(bases)], f"frame {k}") for k in range(n)]


def write_folder(folder: Path, frames: list[bytes]) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for k, data in enumerate(frames):
        (folder / f"frame_{k:05d}.jpg").write_bytes(data)
    return folder


def write_mjpeg(path: Path, frames: list[bytes], width: int, height: int, pts_ms: list[int] | None = None) -> Path:
    """An MJPEG MKV/AVI whose packets are ``frames`` exactly (muxed, not encoded)."""
    with av.open(str(path), "w") as out:
        stream = out.add_stream("mjpeg", rate=30)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuvj420p"
        for k, data in enumerate(frames):
            packet = av.Packet(data)
            packet.stream = stream
            packet.time_base = Fraction(1, 1000)
            packet.pts = packet.dts = pts_ms[k] if pts_ms is not None else k * 33
            out.mux(packet)
    return path


def write_rawvideo(path: Path, frames: list[np.ndarray], pts_ms: list[int]) -> Path:
    """A rawvideo yuyv422 MKV (what a YUYV V4L2 camera delivers per packet)."""
    h, w = frames[0].shape[:2]
    with av.open(str(path), "w") as out:
        stream = out.add_stream("rawvideo", rate=30)
        stream.width, stream.height, stream.pix_fmt = w, h, "yuyv422"
        for frame, pts in zip(frames, pts_ms, strict=True):
            vf = av.VideoFrame.from_ndarray(frame, format="yuyv422")
            vf.pts, vf.time_base = pts, Fraction(1, 1000)
            for packet in stream.encode(vf):
                packet.pts = packet.dts = pts
                packet.time_base = Fraction(1, 1000)
                out.mux(packet)
        for packet in stream.encode(None):
            out.mux(packet)
    return path


def camera_rig(**device: Any) -> dict[str, Any]:
    """A one-camera rig dict for ``parse_rig``."""
    return {
        "rig": "camera-test",
        "output": {"compression": "zstd", "flush_seconds": 0.5},
        "devices": {"front": {"kind": "camera", "backend": "fake", **device}},
    }


def psnr(a: np.ndarray, b: np.ndarray) -> float:
    mse = float(np.mean((a.astype(np.float64) - b.astype(np.float64)) ** 2))
    return 10 * np.log10(255.0**2 / mse) if mse else float("inf")
