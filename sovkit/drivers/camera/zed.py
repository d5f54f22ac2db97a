"""ZED 2/2i/Mini: the ZED SDK (pyzed) when importable, else the camera's own UVC stream.

As a UVC device the ZED sends both eyes side by side in one YUYV frame (2x2208x1242@15,
2x1920x1080@30, 2x1280x720@60, 2x672x376@100); it offers no MJPEG, so each recorded eye is
cut out of the frame and encoded on the host. Both eyes carry the kernel buffer time of
the frame. With the SDK the stamp is the SDK's image timestamp (CLOCK_REALTIME, mapped
onto the host timeline), the frame number counts the frames the SDK dropped, and
exposure, gain and the factory calibration come from the camera.
"""

from __future__ import annotations

import importlib
import io
import logging
import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import numpy.typing as npt
from PIL import Image

from sovkit.drivers.camera.calibration import CameraCalibration, from_intrinsics, load_calibration
from sovkit.drivers.camera.config import CameraConfig
from sovkit.drivers.camera.jpeg import YuyvJpegEncoder, split_side_by_side, yuyv_array
from sovkit.drivers.camera.source import CapturedFrame, host_from_realtime, missing_sdk
from sovkit.drivers.camera.uvc import PacketReader, list_cameras, open_v4l2, resolve_device
from sovkit.errors import ConfigError, DeviceError
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)
SDK_RESOLUTION = {2208: "HD2K", 1920: "HD1080", 1280: "HD720", 672: "VGA"}


def find_zed_uvc(device: str) -> str:
    """``auto`` -> the first V4L2 device named like a ZED; else as for UVC cameras."""
    if device != "auto":
        return resolve_device(device)
    for entry in list_cameras():
        if "ZED" in entry.upper():
            return entry.split(" ", 1)[0]
    raise DeviceError(f"no ZED among the V4L2 devices: {', '.join(list_cameras()) or 'none'}")


def split_eyes(data: bytes, width: int, height: int) -> dict[str, npt.NDArray[np.uint8]]:
    """One side-by-side YUYV frame (2*width x height, as read) -> {"left": .., "right": ..} YUYV views."""
    left, right = split_side_by_side(yuyv_array(data, 2 * width, height))
    return {"left": left, "right": right}


def encode_bgra(data: Any, quality: int) -> bytes:
    """A [h, w, 4] BGRA array (ZED SDK ``Mat``) -> JPEG."""
    h, w = data.shape[:2]
    image = Image.frombuffer("RGB", (w, h), data, "raw", "BGRX", data.strides[0], 1)
    out = io.BytesIO()
    image.save(out, "JPEG", quality=quality)
    return out.getvalue()


def _setting(camera: Any, setting: Any) -> float:
    """``get_camera_settings`` returns an int (SDK 3) or (error, int) (SDK 4)."""
    value = camera.get_camera_settings(setting)
    return float(value[1] if isinstance(value, tuple) else value)


class ZedSource:
    """``backend: zed``: one or both eyes of a ZED stereo camera."""

    def __init__(self, name: str, config: CameraConfig) -> None:
        self.name = name
        self.config = config
        self.eyes: tuple[str, ...] = tuple(config.eyes)
        self.sl: Any = None
        if config.zed_sdk != "never":
            try:
                self.sl = importlib.import_module("pyzed.sl")
            except ImportError as exc:
                if config.zed_sdk == "always":
                    raise missing_sdk("zed", "pyzed") from exc
        self.exposure = self.sl is not None
        self.encoders = {eye: YuyvJpegEncoder(config.width, config.height, config.jpeg_quality) for eye in self.eyes}
        self._file_cal = (
            {eye: load_calibration(config.calibration, config.width, config.height, eye) for eye in self.eyes}
            if config.calibration
            else {}
        )
        self._sdk_cal: dict[str, CameraCalibration] = {}
        self.reader: PacketReader | None = None
        self.camera: Any = None
        self.grabbed = 0
        self.sdk_encoded = 0

    @property
    def mode(self) -> str:
        """'sdk' or 'uvc'."""
        return "sdk" if self.sl is not None else "uvc"

    def open(self) -> None:
        """Open through the SDK, or the side-by-side UVC stream (YUYV, 2x wide)."""
        c = self.config
        if self.sl is not None:
            self._open_sdk()
            return
        path = find_zed_uvc(c.device)
        container = open_v4l2(path, 2 * c.width, c.height, c.fps, "yuyv422")
        self.reader = PacketReader(
            container, period_ns=c.period_ns, stamp_offset_ns=round(c.stamp_offset_ms * 1e6), name=self.name
        )

    def frames(self, stop: threading.Event) -> Iterator[CapturedFrame]:
        """Each recorded eye of every frame, with the frame's stamp and number."""
        if self.sl is not None:
            yield from self._sdk_frames(stop)
            return
        if self.reader is None:
            raise DeviceError(f"{self.name}: ZED not open")
        c = self.config
        for data, seq, stamp, log_ns in self.reader.packets(stop):
            halves = split_eyes(data, c.width, c.height)
            for eye in self.eyes:
                yield CapturedFrame(self.encoders[eye].encode(halves[eye]), seq, stamp, log_ns, eye)
        if not stop.is_set():
            raise DeviceError(f"{self.name}: the ZED stopped delivering frames (unplugged?)")

    def close(self) -> None:
        """Release the camera."""
        if self.reader is not None:
            self.reader.container.close()
            self.reader = None
        if self.camera is not None:
            self.camera.close()
            self.camera = None

    def calibration(self, eye: str) -> CameraCalibration | None:
        """The calibration file's, else the SDK's factory calibration, else None."""
        return self._file_cal.get(eye) or self._sdk_cal.get(eye)

    def stats(self) -> dict[str, float | int | str]:
        """Mode, host encodes and clock."""
        return {
            "format": f"zed {self.mode} " + ("bgra" if self.sl is not None else "yuyv422") + " + host jpeg",
            "host_encoded": sum(e.frames for e in self.encoders.values()) + self.sdk_encoded,
            "clock": "sdk realtime" if self.sl is not None else (self.reader.clock if self.reader else ""),
        }

    # ZED SDK ------------------------------------------------------------------------------

    def _open_sdk(self) -> None:
        sl, c = self.sl, self.config
        init = sl.InitParameters()
        init.camera_resolution = getattr(sl.RESOLUTION, SDK_RESOLUTION[c.width])
        init.camera_fps = int(c.fps)
        init.depth_mode = sl.DEPTH_MODE.NONE
        if c.device.isdigit():
            (init.set_from_serial_number if int(c.device) >= 1000 else init.set_from_camera_id)(int(c.device))
        elif c.device != "auto":
            raise ConfigError(
                f"{self.name}: with the ZED SDK, device is auto, a camera id or a serial number "
                f"(got {c.device!r}; for a /dev/video path set zed_sdk: never)"
            )
        camera = sl.Camera()
        err = camera.open(init)
        if err != sl.ERROR_CODE.SUCCESS:
            raise DeviceError(f"{self.name}: ZED SDK cannot open the camera ({c.device}): {err}")
        self.camera = camera
        self._sdk_cal = self._read_sdk_calibration()

    def _read_sdk_calibration(self) -> dict[str, CameraCalibration]:
        c = self.config
        info = self.camera.get_camera_information()
        conf = getattr(info, "camera_configuration", info)
        raw = conf.calibration_parameters_raw
        baseline_m = float(raw.get_camera_baseline()) / 1000.0 if hasattr(raw, "get_camera_baseline") else 0.0
        out = {}
        for eye, cam in (("left", raw.left_cam), ("right", raw.right_cam)):
            k = (cam.fx, 0.0, cam.cx, 0.0, cam.fy, cam.cy, 0.0, 0.0, 1.0)
            d = [float(v) for v in list(cam.disto)[:5]]  # k1 k2 p1 p2 k3
            tx = -cam.fx * baseline_m if eye == "right" else 0.0
            out[eye] = from_intrinsics(c.width, c.height, k, d, tx=tx, source=f"ZED SDK factory ({eye})")
        return out

    def _sdk_frames(self, stop: threading.Event) -> Iterator[CapturedFrame]:
        sl, c, camera = self.sl, self.config, self.camera
        if camera is None:
            raise DeviceError(f"{self.name}: ZED not open")
        runtime = sl.RuntimeParameters()
        views = {"left": sl.VIEW.LEFT_UNRECTIFIED, "right": sl.VIEW.RIGHT_UNRECTIFIED}
        mats = {eye: sl.Mat() for eye in self.eyes}
        offset = round(c.stamp_offset_ms * 1e6)
        period_us = 1e6 / c.fps
        while not stop.is_set():
            err = camera.grab(runtime)
            log_ns = now_ns()
            if err != sl.ERROR_CODE.SUCCESS:
                if "NOT_DETECTED" in str(err) or "FAILURE" in str(err):
                    raise DeviceError(f"{self.name}: ZED grab failed: {err}")
                continue
            stamp = host_from_realtime(int(camera.get_timestamp(sl.TIME_REFERENCE.IMAGE).get_nanoseconds())) - offset
            seq = self.grabbed + int(camera.get_frame_dropped_count())
            self.grabbed += 1
            extra: dict[str, float | int | str] = {
                "exposure_us": _setting(camera, sl.VIDEO_SETTINGS.EXPOSURE) / 100.0 * period_us,
                "gain": _setting(camera, sl.VIDEO_SETTINGS.GAIN),
                "gain_unit": "percent",
                "white_balance_k": _setting(camera, sl.VIDEO_SETTINGS.WHITEBALANCE_TEMPERATURE),
            }
            for eye in self.eyes:
                camera.retrieve_image(mats[eye], views[eye])
                jpeg = encode_bgra(mats[eye].get_data(), c.jpeg_quality)
                self.sdk_encoded += 1
                yield CapturedFrame(jpeg, seq, stamp, log_ns, eye, extra)
