"""The camera driver: a frame source (by backend name) feeding :class:`CameraRecords`."""

from __future__ import annotations

import logging
import threading
from pathlib import Path

from sovkit.drivers.base import ThreadedDriver
from sovkit.drivers.camera.config import CameraConfig
from sovkit.drivers.camera.source import FrameSource, make_source
from sovkit.drivers.camera.stream import CameraRecords
from sovkit.errors import ConfigError, DeviceError
from sovkit.record import TopicSpec

log = logging.getLogger(__name__)


class CameraDriver(ThreadedDriver):
    """``kind: camera``: records ``/camera/<name>/...``; reopens the camera after an unplug.

    A stereo source's first eye is published as ``/camera/<name>/...`` and each further eye
    as ``/camera/<name>/<eye>/...``, so alignment finds every camera under its rig name.
    """

    def __init__(self, name: str, config: CameraConfig, *, backoff: tuple[float, float] = (0.5, 5.0)) -> None:
        super().__init__(name)
        self.config = config
        self.source: FrameSource = make_source(name, config)
        self.backoff = backoff
        stereo = self.source.eyes != ("",)
        self.records: dict[str, CameraRecords] = {}
        for i, eye in enumerate(self.source.eyes):
            self.records[eye] = CameraRecords(
                name if i == 0 else f"{name}/{eye}",
                config.width,
                config.height,
                config.fps,
                frame_id=f"camera_{name}_{eye}" if stereo else f"camera_{name}",
                exposure=self.source.exposure,
            )
        self.disconnects = 0
        self.reconnects = 0
        self.ended = False

    def describe(self) -> list[TopicSpec]:
        """Image, camera_info (and exposure) topics of every recorded eye."""
        return [spec for rec in self.records.values() for spec in rec.describe()]

    def open(self) -> None:
        """Open the camera (DeviceError if absent, busy or lacking the format)."""
        self.source.open()
        for eye, rec in self.records.items():
            cal = self.source.calibration(eye)
            if cal is not None:
                try:
                    rec.set_calibration(cal)
                except ValueError as exc:
                    raise ConfigError(f"{self.name}: {exc}") from exc

    def run(self, stop: threading.Event) -> None:
        """Stream frames; after a DeviceError close, wait, reopen, go on."""
        try:
            while not stop.is_set():
                try:
                    for f in self.source.frames(stop):
                        self.emit(self.records[f.eye].frame(f.jpeg, f.sequence, f.stamp_ns, f.log_ns, **f.extra))
                except DeviceError as exc:
                    self.disconnects += 1
                    log.warning("%s: %s; reopening", self.name, exc)
                    self.source.close()
                    if not self._reopen(stop):
                        return
                    continue
                if not stop.is_set():
                    self.ended = True
                    log.info("%s: the camera source ended", self.name)
                return
        finally:
            self.source.close()

    def _reopen(self, stop: threading.Event) -> bool:
        delay, limit = self.backoff
        while not stop.wait(delay):
            try:
                self.source.open()
            except DeviceError as exc:
                log.debug("%s: still unavailable: %s", self.name, exc)
                delay = min(delay * 2, limit)
                continue
            self.reconnects += 1
            log.warning("%s: camera back", self.name)
            return True
        return False

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """The calibration file as given (the recorder stores it in the log beside rig.yaml)."""
        path = self.config.calibration
        if not path:
            return []
        media = "application/yaml" if Path(path).suffix.lower() in (".yaml", ".yml") else "text/plain"
        try:
            return [(f"camera_{self.name}_{Path(path).name}", media, Path(path).read_bytes())]
        except OSError as exc:
            raise ConfigError(f"{self.name}: cannot read calibration {path} ({exc.strerror})") from exc

    def stats(self) -> dict[str, float | int | str]:
        """Frame counters (summed over eyes), backend and link counters."""
        out: dict[str, float | int | str] = {}
        for rec in self.records.values():
            for key, value in rec.stats().items():
                prev = out.get(key)
                out[key] = prev + value if isinstance(prev, int | float) and isinstance(value, int | float) else value
        if len(self.records) > 1:
            out["eyes"] = ",".join(self.records)
        out.update(self.source.stats())
        out.update(disconnects=self.disconnects, reconnects=self.reconnects)
        if self.ended:
            out["ended"] = "source ended"
        out.update(self.supervision_stats())
        return out
