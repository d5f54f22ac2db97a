"""``kind: camera`` in a rig file: one frozen, validated config for every backend."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

Backend = Literal["uvc", "zed", "oak", "fake"]
Eye = Literal["left", "right"]

# ZED 2/2i/Mini over USB: per-eye size -> frame rates the camera offers (side-by-side is 2x wide)
ZED_MODES: dict[tuple[int, int], tuple[int, ...]] = {
    (2208, 1242): (15,),
    (1920, 1080): (15, 30),
    (1280, 720): (15, 30, 60),
    (672, 376): (15, 30, 60, 100),
}


def zed_modes_text() -> str:
    """'2208x1242@15, 1920x1080@15/30, ...' for error messages."""
    return ", ".join(f"{w}x{h}@{'/'.join(map(str, r))}" for (w, h), r in ZED_MODES.items())


@dataclass(frozen=True)
class CameraConfig:
    """A camera of a rig.

    ``device`` is, per backend: ``uvc`` a V4L2 index (``0``), path (``/dev/video0``) or
    by-id link; ``zed`` the same (UVC mode) or a serial number / ``auto`` with the ZED SDK;
    ``oak`` ``auto``, an MXID or an IP; ``fake`` an MJPEG video file, a folder of JPEG
    files or ``sim:SCENARIO.yaml``. ``width``/``height`` are per eye for the ZED.
    """

    kind: Literal["camera"]
    backend: Backend
    device: str
    width: int = 1280
    height: int = 720
    fps: float = 30
    pixel_format: Literal["auto", "mjpeg", "yuyv"] = "auto"  # uvc: auto = MJPEG, else YUYV + encode
    jpeg_quality: int = 90  # only used where the host has to encode (YUYV, ZED eyes)
    eyes: list[Eye] = field(default_factory=lambda: ["left"])  # zed: which eyes are recorded
    zed_sdk: Literal["auto", "always", "never"] = "auto"  # zed: use pyzed when importable
    calibration: str | None = None  # ZED SN<serial>.conf or a ROS camera_info YAML
    stamp_offset_ms: float = 0.0  # subtracted from the capture stamp (measured exposure-to-stamp delay)
    # fake backend only
    drop_every: int = 0  # drop every Nth frame (the sequence still counts it)
    jitter_ms: float = 0.0  # extra delivery latency, uniform in [0, jitter_ms]; stamps stay exact
    stamp_jitter_ms: float = 0.0  # noise on the reported capture stamp, uniform in ±stamp_jitter_ms
    loop: bool = True  # start the video/folder again when it ends
    seed: int = 0
    report: str | None = None  # write a JSON report of every frame sent (truth for tests)

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 8192 and 16 <= self.height <= 8192):
            raise ValueError(f"size {self.width}x{self.height}: expected 16..8192 pixels per side")
        if self.width % 2 or self.height % 2:
            raise ValueError(f"size {self.width}x{self.height}: width and height must be even")
        if not 0 < self.fps <= 240:
            raise ValueError(f"fps {self.fps}: expected more than 0 and at most 240")
        if not 1 <= self.jpeg_quality <= 100:
            raise ValueError(f"jpeg_quality {self.jpeg_quality}: expected 1..100")
        if not self.device:
            raise ValueError("device: empty; give a device, a video file or an image folder")
        if not self.eyes or len(set(self.eyes)) != len(self.eyes):
            raise ValueError(f"eyes {self.eyes}: expected [left], [right] or [left, right]")
        if self.drop_every < 0 or self.jitter_ms < 0 or self.stamp_jitter_ms < 0:
            raise ValueError("drop_every, jitter_ms and stamp_jitter_ms must not be negative")
        if self.backend == "zed":
            rates = ZED_MODES.get((self.width, self.height))
            if rates is None or self.fps not in rates:
                raise ValueError(
                    f"a ZED offers no {self.width}x{self.height}@{self.fps:g} per eye; modes: {zed_modes_text()}"
                )
        elif self.eyes != ["left"]:
            raise ValueError(f"eyes: only for backend zed (this camera is {self.backend})")

    @property
    def period_ns(self) -> int:
        """Nominal frame period."""
        return round(1e9 / self.fps)
