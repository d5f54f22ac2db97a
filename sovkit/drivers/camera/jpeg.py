"""Host-side JPEG encoding, only for cameras that send no MJPEG (YUYV), and the ZED split.

YUYV (BT.601, limited range) goes through swscale (PyAV) to full-range YCbCr 4:4:4 planes,
which libjpeg-turbo (Pillow) encodes as 4:2:2 JPEG: the colour conversion JPEG expects,
without a detour through RGB. A 1280x720 frame takes about 6.5 ms on one core (OpenCV's
cvtColor + imencode: 3.5 ms; OpenCV is not a dependency of the recording path).
"""

from __future__ import annotations

import io

import av
import numpy as np
import numpy.typing as npt
from PIL import Image

from sovkit.errors import DeviceError


def yuyv_array(data: bytes | memoryview, width: int, height: int) -> npt.NDArray[np.uint8]:
    """A YUYV frame as delivered (rows may be padded) -> [height, width, 2] uint8 view."""
    if len(data) % height:
        raise DeviceError(f"YUYV frame of {len(data)} bytes is not {height} rows")
    stride = len(data) // height
    if stride < 2 * width:
        raise DeviceError(f"YUYV frame of {len(data)} bytes is smaller than {width}x{height}")
    rows = np.frombuffer(data, dtype=np.uint8).reshape(height, stride)
    return rows[:, : 2 * width].reshape(height, width, 2)


def split_side_by_side(frame: npt.NDArray[np.uint8]) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """Left and right eye of a side-by-side stereo frame [h, 2w, c] (views, no copy).

    The ZED sends the left eye in the left half. A YUYV macropixel covers two pixels, and
    every ZED eye width is even, so the cut never splits a macropixel.
    """
    width = frame.shape[1]
    if width % 4:
        raise ValueError(f"side-by-side width {width}: expected a multiple of 4 (two even eyes)")
    half = width // 2
    return frame[:, :half], frame[:, half:]


class YuyvJpegEncoder:
    """Encode YUYV frames of one size as JPEG (quality as in libjpeg, 4:2:2)."""

    def __init__(self, width: int, height: int, quality: int = 90) -> None:
        self.width, self.height, self.quality = width, height, quality
        self.frames = 0

    def encode(self, yuyv: npt.NDArray[np.uint8]) -> bytes:
        """One [height, width, 2] YUYV image -> JPEG bytes."""
        if yuyv.shape != (self.height, self.width, 2):
            raise ValueError(f"YUYV image {yuyv.shape}: expected ({self.height}, {self.width}, 2)")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(yuyv), format="yuyv422")
        planar = frame.reformat(format="yuvj444p")
        w, h = planar.width, planar.height
        bands = [
            Image.frombuffer("L", (w, h), np.frombuffer(memoryview(p), np.uint8), "raw", "L", p.line_size, 1)
            for p in planar.planes  # views of the planes, no copy
        ]
        out = io.BytesIO()
        Image.merge("YCbCr", bands).save(out, "JPEG", quality=self.quality, subsampling=1)
        self.frames += 1
        return out.getvalue()


def rgb_to_yuyv(rgb: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
    """[h, w, 3] RGB -> [h, w, 2] YUYV (BT.601 limited range), as a UVC camera sends it."""
    frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24").reformat(format="yuyv422")
    return np.asarray(frame.to_ndarray(), dtype=np.uint8)


def decode_rgb(jpeg: bytes) -> npt.NDArray[np.uint8]:
    """JPEG -> [h, w, 3] RGB (for checks and tools; the recording path never decodes)."""
    with Image.open(io.BytesIO(jpeg)) as im:
        return np.asarray(im.convert("RGB"))
