"""UVC cameras through PyAV's ``v4l2`` input: MJPEG packets passed through untouched.

The camera is asked for MJPEG at the configured size and rate; each packet *is* the
camera's JPEG, copied once out of the kernel buffer. FFmpeg's v4l2 input sets a packet's
pts to the kernel buffer timestamp (µs, CLOCK_MONOTONIC for uvcvideo), which
:class:`PacketReader` maps to the host timeline with ``HOST.from_monotonic``. Only when the
camera offers no MJPEG is YUYV read and encoded on the host, and the log says so.

:class:`PacketReader` works on any PyAV container, so the same packet path is tested on
MJPEG files the tests write (no camera needed).
"""

from __future__ import annotations

import contextlib
import errno
import logging
import re
import threading
import time
from collections.abc import Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import av.logging

from sovkit.drivers.camera.calibration import CameraCalibration, load_calibration
from sovkit.drivers.camera.config import CameraConfig
from sovkit.drivers.camera.jpeg import YuyvJpegEncoder, yuyv_array
from sovkit.drivers.camera.source import CapturedFrame, host_from_realtime
from sovkit.errors import DeviceError
from sovkit.timebase import HOST, now_ns

log = logging.getLogger(__name__)
PIXEL_FORMATS = {"mjpeg": "mjpeg", "yuyv": "yuyv422"}
_FORMAT_LINE = re.compile(r"^\s*(Compressed|Raw)\s*:\s*(\S+)\s+:\s*(.*?)\s+:(.*)$")  # "YUYV 4:2:2" has colons
_SIZE = re.compile(r"\d+x\d+|\{[^}]*\}x\{[^}]*\}")
NEAR_NS = 10_000_000_000  # a pts within 10 s of a clock's reading is on that clock


class FormatNotOffered(DeviceError):
    """The camera lacks the requested pixel format or size (the message lists its offer)."""


def list_cameras() -> list[str]:
    """'/dev/video0 (HD Webcam)' for every V4L2 device the kernel has."""
    out = []
    for node in sorted(Path("/sys/class/video4linux").glob("video*")):
        try:
            label = (node / "name").read_text(encoding="utf-8").strip()
        except OSError:
            label = "?"
        out.append(f"/dev/{node.name} ({label})")
    return out


def resolve_device(device: str) -> str:
    """An index (``0``), a path or a by-id link -> the device path; DeviceError if absent."""
    path = f"/dev/video{device}" if device.isdigit() else device
    if not Path(path).exists():
        present = ", ".join(list_cameras()) or "none"
        raise DeviceError(f"no camera at {path}; V4L2 devices here: {present}")
    return path


def parse_format_list(text: str) -> list[tuple[str, str, list[str]]]:
    """FFmpeg's ``-list_formats all`` lines -> [(pix_fmt, description, sizes)]."""
    out = []
    for line in text.splitlines():
        m = _FORMAT_LINE.match(line)
        if m:
            out.append((m.group(2), m.group(3), _SIZE.findall(m.group(4))))
    return out


def offered_formats(path: str) -> list[tuple[str, str, list[str]]]:
    """What the camera at ``path`` offers (VIDIOC_ENUM_FMT/FRAMESIZES, via FFmpeg's listing)."""
    old = av.logging.get_level()
    av.logging.set_level(av.logging.INFO)
    try:
        with av.logging.Capture(local=True) as logs, contextlib.suppress(av.error.FFmpegError, OSError):
            av.open(path, format="v4l2", options={"list_formats": "all"}).close()
    finally:
        av.logging.set_level(old)
    text = "".join(str(entry[2]) for entry in logs if "v4l2" in str(entry[1]))
    return parse_format_list(text)


def formats_text(formats: list[tuple[str, str, list[str]]]) -> str:
    """'mjpeg (Motion-JPEG): 1280x720 640x480; yuyv422 (YUYV 4:2:2): 640x480'."""
    return "; ".join(f"{fmt} ({desc}): {' '.join(sizes) or '?'}" for fmt, desc, sizes in formats) or "none listed"


def open_v4l2(path: str, width: int, height: int, fps: float, pix_fmt: str) -> Any:
    """Open a V4L2 camera in ``pix_fmt`` (mjpeg | yuyv422); clear DeviceErrors otherwise."""
    options = {"input_format": pix_fmt, "video_size": f"{width}x{height}", "framerate": f"{fps:g}"}
    try:
        container = av.open(path, format="v4l2", options=options)
    except av.error.FFmpegError as exc:
        code = getattr(exc, "errno", None)
        if code == errno.EBUSY:
            raise DeviceError(f"{path} is busy: another program has the camera open (see: fuser {path})") from exc
        if code in (errno.EACCES, errno.EPERM):
            raise DeviceError(f"{path}: permission denied (add the user to the 'video' group)") from exc
        if code == errno.ENOTTY:
            raise DeviceError(f"{path} is not a V4L2 camera") from exc
        if code in (errno.ENOENT, errno.ENODEV, errno.ENXIO):
            raise DeviceError(f"no camera at {path} ({exc.strerror})") from exc
        offered = formats_text(offered_formats(path))
        wanted = f"{pix_fmt} {width}x{height}@{fps:g}"
        raise FormatNotOffered(f"{path} does not offer {wanted}; it offers: {offered}") from exc
    stream = container.streams.video[0]
    got = (stream.codec_context.width, stream.codec_context.height)
    if got != (width, height):
        container.close()
        offered = formats_text(offered_formats(path))
        raise FormatNotOffered(f"{path} gives {got[0]}x{got[1]} {pix_fmt}, not {width}x{height}; it offers: {offered}")
    rate = stream.guessed_rate or stream.average_rate
    if rate and abs(float(rate) - fps) > 0.01 * fps:
        log.warning("%s: camera runs at %.3g fps, not the configured %g", path, float(rate), fps)
    return container


class PacketReader:
    """Packets of a PyAV container -> (bytes, sequence, capture stamp, receive time).

    The stamp comes from the packet's pts: on CLOCK_MONOTONIC (kernel buffer time) or
    CLOCK_REALTIME it is mapped onto the host timeline; otherwise the receive time is used
    and a warning says so. Without a device counter the sequence is the frame number
    inferred from the stamps at the nominal rate, so a lost frame is a sequence gap.
    """

    def __init__(self, container: Any, *, period_ns: int, stamp_offset_ns: int = 0, name: str = "camera") -> None:
        self.container = container
        self.stream = container.streams.video[0]
        self.period_ns = period_ns
        self.stamp_offset_ns = stamp_offset_ns
        self.name = name
        self.clock = ""  # monotonic | realtime | receive, decided on the first packet
        self.packets_read = 0
        tb = self.stream.time_base or Fraction(1, 1_000_000)
        self._num, self._den = tb.numerator * 1_000_000_000, tb.denominator
        self._seq = -1
        self._last_stamp = 0

    @property
    def codec(self) -> str:
        """Codec of the stream (mjpeg, rawvideo)."""
        return str(self.stream.codec_context.name)

    def _classify(self, pts_ns: int | None) -> str:
        if pts_ns is not None and abs(pts_ns - time.monotonic_ns()) < NEAR_NS:
            return "monotonic"
        if pts_ns is not None and abs(pts_ns - time.time_ns()) < NEAR_NS:
            return "realtime"
        log.warning(
            "%s: packet times are not on a host clock; stamping frames with their receive "
            "time (USB/scheduling jitter included)",
            self.name,
        )
        return "receive"

    def packets(self, stop: threading.Event) -> Iterator[tuple[bytes, int, int, int]]:
        """Until ``stop`` or the end of the stream; raises DeviceError on read errors."""
        demux = self.container.demux(self.stream)
        while not stop.is_set():
            try:
                packet = next(demux)
            except StopIteration:
                return
            except av.error.FFmpegError as exc:
                raise DeviceError(f"{self.name}: read failed: {exc}") from exc
            log_ns = now_ns()
            if packet.size == 0:
                continue
            pts_ns = None if packet.pts is None else packet.pts * self._num // self._den
            if not self.clock:
                self.clock = self._classify(pts_ns)
            stamp = self._stamp(pts_ns, log_ns) - self.stamp_offset_ns
            if self._seq < 0 or self.clock == "receive":
                self._seq += 1
            else:
                self._seq += max(1, round((stamp - self._last_stamp) / self.period_ns))
            self._last_stamp = stamp
            self.packets_read += 1
            yield bytes(packet), self._seq, stamp, log_ns

    def _stamp(self, pts_ns: int | None, log_ns: int) -> int:
        if pts_ns is None or self.clock == "receive":
            return log_ns
        if self.clock == "monotonic":
            return HOST.from_monotonic(pts_ns)
        return host_from_realtime(pts_ns)


class UvcSource:
    """A UVC camera: MJPEG passthrough, YUYV + host JPEG only as a fallback."""

    exposure = False

    def __init__(self, name: str, config: CameraConfig) -> None:
        self.name = name
        self.config = config
        self.eyes: tuple[str, ...] = ("",)
        self.path = ""
        self.pix_fmt = ""
        self.reader: PacketReader | None = None
        self.encoder: YuyvJpegEncoder | None = None
        self._calibration = (
            load_calibration(config.calibration, config.width, config.height) if config.calibration else None
        )

    def open(self) -> None:
        """Open the camera, MJPEG first (``pixel_format: auto``)."""
        c = self.config
        self.path = resolve_device(c.device)
        choice = PIXEL_FORMATS.get(c.pixel_format)
        if choice is None:  # auto
            try:
                container = open_v4l2(self.path, c.width, c.height, c.fps, "mjpeg")
            except FormatNotOffered:
                if any(fmt == "mjpeg" for fmt, _, _ in offered_formats(self.path)):
                    raise
                log.warning(
                    "%s: %s offers no MJPEG; recording YUYV and encoding JPEG on the host "
                    "(q=%d, about 6.5 ms of CPU per 1280x720 frame)",
                    self.name,
                    self.path,
                    c.jpeg_quality,
                )
                container, choice = open_v4l2(self.path, c.width, c.height, c.fps, "yuyv422"), "yuyv422"
            else:
                choice = "mjpeg"
        else:
            container = open_v4l2(self.path, c.width, c.height, c.fps, choice)
        self.pix_fmt = choice
        self.encoder = YuyvJpegEncoder(c.width, c.height, c.jpeg_quality) if choice == "yuyv422" else None
        self.reader = PacketReader(
            container, period_ns=c.period_ns, stamp_offset_ns=round(c.stamp_offset_ms * 1e6), name=self.name
        )

    def frames(self, stop: threading.Event) -> Iterator[CapturedFrame]:
        """JPEG frames; the stream ending means the camera went away."""
        if self.reader is None:
            raise DeviceError(f"{self.name}: camera not open")
        c, enc = self.config, self.encoder
        for data, seq, stamp, log_ns in self.reader.packets(stop):
            jpeg = data if enc is None else enc.encode(yuyv_array(data, c.width, c.height))
            yield CapturedFrame(jpeg, seq, stamp, log_ns)
        if not stop.is_set():
            raise DeviceError(f"{self.name}: {self.path} stopped delivering frames (unplugged?)")

    def close(self) -> None:
        """Release the camera."""
        if self.reader is not None:
            self.reader.container.close()
            self.reader = None

    def calibration(self, eye: str) -> CameraCalibration | None:
        """From the configured calibration file (UVC cameras carry none)."""
        return self._calibration

    def stats(self) -> dict[str, float | int | str]:
        """Format and clock in use."""
        r = self.reader
        return {
            "format": "mjpeg passthrough" if self.pix_fmt == "mjpeg" else f"{self.pix_fmt} + host jpeg",
            "host_encoded": self.encoder.frames if self.encoder else 0,
            "clock": r.clock if r else "",
        }
