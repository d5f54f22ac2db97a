"""Luxonis OAK through depthai: the on-device MJPEG encoder, zero host encoding.

The colour camera (CAM_A) feeds the device's VideoEncoder in MJPEG mode; the host only
copies the bitstream out of the XLink queue. Each frame's ``getTimestamp()`` is the
device's capture time already converted by depthai to the host's steady clock
(CLOCK_MONOTONIC on Linux) from its continuous device-host clock sync, so it is mapped
with ``HOST.from_monotonic``; ``getSequenceNum()`` is the device's frame counter.
Exposure time, ISO sensitivity, colour temperature and lens position come with every
frame. Works with depthai 2.x (pipeline built on the host, then uploaded) and 3.x.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterator
from datetime import timedelta
from typing import Any

import depthai as dai

from sovkit.drivers.camera.calibration import CameraCalibration, from_intrinsics, load_calibration
from sovkit.drivers.camera.config import CameraConfig
from sovkit.drivers.camera.source import CapturedFrame
from sovkit.errors import ConfigError, DeviceError
from sovkit.timebase import HOST, now_ns

log = logging.getLogger(__name__)
API = int(str(dai.__version__).split(".", 1)[0])
STREAM = "mjpeg"
STALL_NS = 3_000_000_000  # no frame for this long: the device is gone
# size -> (sensor resolution, ISP scale) of the colour camera (IMX378/IMX214 class, 16:9)
OAK_SIZES: dict[tuple[int, int], tuple[str, tuple[int, int]]] = {
    (3840, 2160): ("THE_4_K", (1, 1)),
    (1920, 1080): ("THE_1080_P", (1, 1)),
    (1280, 720): ("THE_1080_P", (2, 3)),
    (960, 540): ("THE_1080_P", (1, 2)),
    (640, 360): ("THE_1080_P", (1, 3)),
}


def timedelta_ns(td: timedelta) -> int:
    """A timedelta as exact integer ns (no float rounding)."""
    return ((td.days * 86_400 + td.seconds) * 1_000_000 + td.microseconds) * 1000


def _mode(config: CameraConfig) -> tuple[str, tuple[int, int]]:
    mode = OAK_SIZES.get((config.width, config.height))
    if mode is None:
        sizes = ", ".join(f"{w}x{h}" for w, h in OAK_SIZES)
        raise ConfigError(f"an OAK colour camera records {sizes}; not {config.width}x{config.height}")
    return mode


def build_pipeline_v2(config: CameraConfig) -> Any:
    """depthai 2.x: ColorCamera -> VideoEncoder(MJPEG) -> XLinkOut ``mjpeg`` (host-side, no device)."""
    resolution, scale = _mode(config)
    pipeline = dai.Pipeline()
    cam = pipeline.create(dai.node.ColorCamera)
    cam.setBoardSocket(dai.CameraBoardSocket.CAM_A)
    cam.setResolution(getattr(dai.ColorCameraProperties.SensorResolution, resolution))
    cam.setIspScale(*scale)
    cam.setVideoSize(config.width, config.height)
    cam.setFps(config.fps)
    enc = pipeline.create(dai.node.VideoEncoder)
    enc.setDefaultProfilePreset(config.fps, dai.VideoEncoderProperties.Profile.MJPEG)
    enc.setQuality(config.jpeg_quality)
    cam.video.link(enc.input)
    xout = pipeline.create(dai.node.XLinkOut)
    xout.setStreamName(STREAM)
    xout.input.setBlocking(False)
    enc.bitstream.link(xout.input)
    return pipeline


def _device_id(info: Any) -> str:
    return str(info.getDeviceId() if hasattr(info, "getDeviceId") else info.getMxId())


def find_device(device: str) -> Any:
    """The DeviceInfo of ``device`` (``auto``, an MXID/device id or a name/IP)."""
    available = list(dai.Device.getAllAvailableDevices())
    if not available:
        raise DeviceError("no OAK device found (depthai sees none; one opened by another program is not listed)")
    if device in ("auto", ""):
        return available[0]
    for info in available:
        if device in (_device_id(info), str(info.name)):
            return info
    seen = ", ".join(f"{_device_id(i)} ({i.name})" for i in available)
    raise DeviceError(f"no OAK device {device!r}; available: {seen}")


class OakSource:
    """``backend: oak``: MJPEG from the device's encoder, device-synced capture stamps."""

    exposure = True

    def __init__(self, name: str, config: CameraConfig) -> None:
        self.name = name
        self.config = config
        self.eyes: tuple[str, ...] = ("",)
        _mode(config)
        self.device: Any = None
        self.pipeline: Any = None
        self.queue: Any = None
        cal = config.calibration
        self._file_cal = load_calibration(cal, config.width, config.height) if cal else None
        self._device_cal: CameraCalibration | None = None

    def open(self) -> None:
        """Find the device, upload the pipeline, start streaming."""
        info = find_device(self.config.device)
        try:
            if API >= 3:
                self._open_v3(info)
            else:
                self.device = dai.Device(build_pipeline_v2(self.config), info)
                self.queue = self.device.getOutputQueue(STREAM, maxSize=8, blocking=False)
        except RuntimeError as exc:
            self.close()
            raise DeviceError(f"{self.name}: cannot start OAK {_device_id(info)}: {exc}") from exc
        self._device_cal = self._read_calibration()

    def _open_v3(self, info: Any) -> None:
        c = self.config
        self.device = dai.Device(info)
        self.pipeline = dai.Pipeline(self.device)  # type: ignore[call-arg]  # depthai 3.x
        cam = self.pipeline.create(dai.node.Camera).build(dai.CameraBoardSocket.CAM_A)
        out = cam.requestOutput((c.width, c.height), type=dai.ImgFrame.Type.NV12, fps=c.fps)
        enc = self.pipeline.create(dai.node.VideoEncoder).build(
            out, frameRate=c.fps, profile=dai.VideoEncoderProperties.Profile.MJPEG, quality=c.jpeg_quality
        )
        self.queue = enc.out.createOutputQueue(maxSize=8, blocking=False)
        self.pipeline.start()

    def _read_calibration(self) -> CameraCalibration | None:
        c = self.config
        try:
            handler = self.device.readCalibration()
            socket = dai.CameraBoardSocket.CAM_A
            k = handler.getCameraIntrinsics(socket, c.width, c.height)
            d = list(handler.getDistortionCoefficients(socket))[:8]  # k1 k2 p1 p2 k3 k4 k5 k6
        except RuntimeError as exc:
            log.warning("%s: the OAK has no readable calibration (%s)", self.name, exc)
            return None
        return from_intrinsics(c.width, c.height, k, d, model="rational_polynomial", source="OAK EEPROM (CAM_A)")

    def frames(self, stop: threading.Event) -> Iterator[CapturedFrame]:
        """Frames until ``stop``; DeviceError when the device goes away or stalls."""
        if self.queue is None:
            raise DeviceError(f"{self.name}: OAK not open")
        offset = round(self.config.stamp_offset_ms * 1e6)
        last = time.monotonic_ns()
        while not stop.is_set():
            try:
                msg = self.queue.tryGet()
            except RuntimeError as exc:
                raise DeviceError(f"{self.name}: OAK connection lost: {exc}") from exc
            if msg is None:
                if time.monotonic_ns() - last > STALL_NS:
                    raise DeviceError(f"{self.name}: no frame from the OAK for {STALL_NS / 1e9:g} s")
                stop.wait(0.004)
                continue
            log_ns, last = now_ns(), time.monotonic_ns()
            stamp = HOST.from_monotonic(timedelta_ns(msg.getTimestamp())) - offset
            extra: dict[str, float | int | str] = {
                "exposure_us": timedelta_ns(msg.getExposureTime()) / 1000.0,
                "gain": float(msg.getSensitivity()),
                "gain_unit": "iso",
                "white_balance_k": float(msg.getColorTemperature()),
                "lens_position": int(msg.getLensPosition()),
            }
            yield CapturedFrame(bytes(msg.getData()), int(msg.getSequenceNum()), stamp, log_ns, "", extra)

    def close(self) -> None:
        """Stop the pipeline and release the device."""
        if self.device is not None:
            try:
                if self.pipeline is not None:  # depthai 3.x
                    self.pipeline.stop()
                self.device.close()
            except RuntimeError as exc:
                log.debug("%s: closing the OAK: %s", self.name, exc)
        self.device = self.pipeline = self.queue = None

    def calibration(self, eye: str) -> CameraCalibration | None:
        """The calibration file's, else the device's EEPROM calibration."""
        return self._file_cal or self._device_cal

    def stats(self) -> dict[str, float | int | str]:
        """Format and clock."""
        return {"format": "oak mjpeg (device encoder)", "host_encoded": 0, "clock": f"depthai {API}.x host-synced"}
