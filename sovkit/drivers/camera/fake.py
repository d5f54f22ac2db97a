"""A fake camera behind the frame-source interface: a video file, an image folder or the simulator.

Frames are "captured" on a fixed grid of the monotonic clock (``t0 + k * period``) and
delivered after an optional random latency, so the capture stamp stays exact while the
arrival jitters, as with a real camera's kernel timestamps. A dropped frame still uses
up its frame number. Everything sent goes into an optional JSON report (the truth tests
compare the log with).
"""

from __future__ import annotations

import hashlib
import importlib
import json
import logging
import random
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import av
from PIL import Image

from sovkit.drivers.camera.calibration import CameraCalibration, load_calibration
from sovkit.drivers.camera.config import CameraConfig
from sovkit.drivers.camera.source import CapturedFrame
from sovkit.errors import ConfigError, DeviceError
from sovkit.timebase import HOST, now_ns

log = logging.getLogger(__name__)
SIM_MODULE = "sovkit.sim.fakes.camera"
IMAGE_SUFFIXES = (".jpg", ".jpeg")


def jpeg_files(folder: Path) -> list[Path]:
    """The JPEG files of a folder, in name order."""
    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def video_packets(path: Path, width: int, height: int) -> Iterator[bytes]:
    """The JPEG packets of an MJPEG video (AVI, MKV, ...), exactly as stored."""
    try:
        container = av.open(str(path))
    except FileNotFoundError as exc:
        raise DeviceError(f"no video file at {path}") from exc
    except (av.error.FFmpegError, OSError) as exc:
        raise ConfigError(f"{path}: not a readable video ({exc})") from exc
    with container:
        if not container.streams.video:
            raise ConfigError(f"{path}: has no video stream")
        stream = container.streams.video[0]
        cc = stream.codec_context
        if cc.name != "mjpeg":
            raise ConfigError(
                f"{path}: video is {cc.name}; the fake camera passes JPEG through, so it needs MJPEG "
                f"(convert: ffmpeg -i {path.name} -c:v mjpeg -q:v 3 out.mkv)"
            )
        if (cc.width, cc.height) != (width, height):
            raise ConfigError(f"{path}: frames are {cc.width}x{cc.height}, the rig says {width}x{height}")
        for packet in container.demux(stream):
            if packet.size:
                yield bytes(packet)


class FakeSource:
    """``backend: fake``: deliver JPEG frames at the configured rate, with optional faults."""

    exposure = False

    def __init__(self, name: str, config: CameraConfig) -> None:
        self.name = name
        self.config = config
        self.eyes: tuple[str, ...] = ("",)
        self.rng = random.Random(config.seed)
        self.sim_path = config.device[4:] if config.device.startswith("sim:") else ""
        self.path = Path(config.device)
        self._sim_class: Any = None
        self._sim_source: Any = None  # built by open(): the road surface and first textures take seconds
        if self.sim_path:
            try:
                self._sim_class = importlib.import_module(SIM_MODULE).SimFrameSource
            except (ImportError, AttributeError) as exc:
                raise ConfigError(
                    f"device {config.device!r}: the simulator's camera renderer ({SIM_MODULE}) "
                    "is not available in this sovkit build; use a video file or an image folder"
                ) from exc
        self._calibration = (
            load_calibration(config.calibration, config.width, config.height) if config.calibration else None
        )
        self.sent: list[dict[str, Any]] = []  # report rows of delivered frames
        self.dropped: list[int] = []
        self.kind = "sim" if self.sim_path else ""  # sim | folder | video, known after open()
        self.loops = 0
        self.ended = False
        self._opened = False

    # the source's frames ----------------------------------------------------------------

    def open(self) -> None:
        """Check that the video, folder or scenario is there and matches the config."""
        c = self.config
        if self.sim_path:
            if not Path(self.sim_path).is_file():
                raise DeviceError(f"{self.name}: no scenario file {self.sim_path}")
            if self._sim_source is not None:
                self._sim_source.close()
            # before the recording's clock starts (the recorder opens every device first)
            self._sim_source = self._sim_class(self.sim_path, c.width, c.height, c.fps)
        elif self.path.is_dir():
            self.kind = "folder"
            files = jpeg_files(self.path)
            if not files:
                raise DeviceError(f"{self.name}: no .jpg/.jpeg files in {self.path}")
            with Image.open(files[0]) as im:
                if im.size != (c.width, c.height):
                    w, h = im.size
                    raise ConfigError(f"{files[0]}: image is {w}x{h}, the rig says {c.width}x{c.height}")
        elif self.path.is_file():
            self.kind = "video"
            next(video_packets(self.path, c.width, c.height), None)
        else:
            raise DeviceError(f"{self.name}: no video file or image folder at {self.path}")
        self._opened = True

    def _jpegs(self) -> Iterator[tuple[bytes, int | None, int]]:
        """(jpeg, true ns or None, source index), looping if configured."""
        c = self.config
        while True:
            index = 0
            try:
                if self.kind == "folder":
                    for f in jpeg_files(self.path):
                        yield f.read_bytes(), None, index
                        index += 1
                else:
                    if not self.path.is_file():
                        raise FileNotFoundError(self.path)
                    for data in video_packets(self.path, c.width, c.height):
                        yield data, None, index
                        index += 1
            except (OSError, av.error.FFmpegError) as exc:  # the fake's "cable": the source went away
                raise DeviceError(f"{self.name}: {self.path} went away ({exc})") from exc
            if not c.loop or index == 0:
                return
            self.loops += 1

    def _sim(self, t0_ns: int) -> Iterator[tuple[bytes, int | None, int]]:
        source = self._sim_source.start(t0_ns)
        for index, (jpeg, true_ns) in enumerate(source):
            yield jpeg, int(true_ns), index

    # delivery ---------------------------------------------------------------------------

    def frames(self, stop: threading.Event) -> Iterator[CapturedFrame]:
        """Frames at the configured rate until ``stop`` or the end of a non-looping source."""
        if not self._opened:
            raise DeviceError(f"{self.name}: fake camera not open")
        c = self.config
        period = c.period_ns
        t0_mono = time.monotonic_ns() + period  # first capture one period from now
        t0 = HOST.from_monotonic(t0_mono)
        source = self._sim(t0) if self.sim_path else self._jpegs()
        for k, (jpeg, true_ns, index) in enumerate(source):
            if stop.is_set():
                return
            capture = true_ns if true_ns is not None else t0 + k * period
            if c.drop_every and (k + 1) % c.drop_every == 0:
                self.dropped.append(k)
                continue
            latency = round(self.rng.uniform(0.0, c.jitter_ms * 1e6)) if c.jitter_ms else 0
            wait_s = (capture + latency - now_ns()) / 1e9
            if wait_s > 0 and stop.wait(wait_s):
                return
            noise = round(self.rng.uniform(-1.0, 1.0) * c.stamp_jitter_ms * 1e6) if c.stamp_jitter_ms else 0
            frame = CapturedFrame(jpeg, k, capture + noise, now_ns())
            if c.report is not None:
                self.sent.append(
                    {
                        "sequence": k,
                        "true_ns": capture,
                        "stamp_ns": frame.stamp_ns,
                        "sent_ns": frame.log_ns,
                        "index": index,
                        "size": len(jpeg),
                        "sha256": hashlib.sha256(jpeg).hexdigest(),
                    }
                )
            yield frame
        self.ended = True

    def close(self) -> None:
        """Stop the simulator's texture thread; write the report (if configured)."""
        c = self.config
        if self._sim_source is not None:
            self._sim_source.close()
        if c.report is None or not self._opened:
            return
        report = {
            "device": c.device,
            "fps": c.fps,
            "width": c.width,
            "height": c.height,
            "drop_every": c.drop_every,
            "jitter_ms": c.jitter_ms,
            "stamp_jitter_ms": c.stamp_jitter_ms,
            "timebase_anchor_realtime_ns": HOST.anchor_realtime_ns,
            "timebase_anchor_monotonic_ns": HOST.anchor_monotonic_ns,
            "frames": self.sent,
            "dropped": self.dropped,
            "loops": self.loops,
            "ended": self.ended,
        }
        Path(c.report).write_text(json.dumps(report))

    def calibration(self, eye: str) -> CameraCalibration | None:
        """From the configured calibration file."""
        return self._calibration

    def stats(self) -> dict[str, float | int | str]:
        """What the fake did."""
        return {
            "format": f"fake {self.kind}",
            "fake_dropped": len(self.dropped),
            "loops": self.loops,
        }
