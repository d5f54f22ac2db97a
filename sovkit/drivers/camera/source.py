"""The frame-source interface every camera backend provides, and the backends by name.

A backend's module is imported only when a rig names it (as python-can does with its
interfaces), so PyAV, depthai or pyzed are needed only by the rigs that use them; a missing
one is a ConfigError that gives the command which installs it.
"""

from __future__ import annotations

import importlib
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol, runtime_checkable

from sovkit.errors import ConfigError
from sovkit.timebase import now_ns

if TYPE_CHECKING:
    from sovkit.drivers.camera.calibration import CameraCalibration
    from sovkit.drivers.camera.config import CameraConfig


@dataclass(frozen=True, slots=True)
class CapturedFrame:
    """One JPEG as the camera delivered it, with honest times (host timeline, int ns).

    ``stamp_ns`` is the capture time mapped from the camera's or kernel's clock,
    ``log_ns`` the host time the frame arrived; ``sequence`` the camera's frame number.
    """

    jpeg: bytes
    sequence: int
    stamp_ns: int
    log_ns: int
    eye: str = ""  # "" for a mono camera, "left"/"right" for a stereo eye
    extra: dict[str, float | int | str] = field(default_factory=dict)  # exposure, gain, ...


@runtime_checkable
class FrameSource(Protocol):
    """What :class:`~sovkit.drivers.camera.driver.CameraDriver` needs from a backend."""

    eyes: tuple[str, ...]  # streams it delivers, ("",) for a mono camera
    exposure: bool  # whether frames carry exposure/gain in ``extra``

    def open(self) -> None:
        """Open the device; DeviceError if it is absent, busy or lacks the format."""

    def frames(self, stop: threading.Event) -> Iterator[CapturedFrame]:
        """Frames until ``stop`` is set or the source ends; DeviceError on unplug."""

    def close(self) -> None:
        """Release the device (idempotent)."""

    def calibration(self, eye: str) -> CameraCalibration | None:
        """The calibration of ``eye`` (file or device), or None; valid after open()."""

    def stats(self) -> dict[str, float | int | str]:
        """Backend counters (format, host encodes, ...)."""


BACKENDS: dict[str, tuple[str, str]] = {
    "uvc": ("sovkit.drivers.camera.uvc", "UvcSource"),
    "zed": ("sovkit.drivers.camera.zed", "ZedSource"),
    "oak": ("sovkit.drivers.camera.oak", "OakSource"),
    "fake": ("sovkit.drivers.camera.fake", "FakeSource"),
}
INSTALL: dict[str, str] = {
    "av": "pip install 'sovkit[camera]'  (PyAV)",
    "PIL": "pip install 'sovkit[camera]'  (Pillow)",
    "depthai": "pip install 'sovkit[oak]'  (depthai)",
    "pyzed": "install the ZED SDK, then: python3 /usr/local/zed/get_python_api.py  (pyzed)",
}


def missing_sdk(backend: str, package: str) -> ConfigError:
    """The error for a backend whose SDK is not importable."""
    how = INSTALL.get(package.split(".", maxsplit=1)[0], f"pip install {package}")
    return ConfigError(f"camera backend {backend!r} needs {package!r}, which is not installed; install it with: {how}")


def source_class(backend: str) -> type[FrameSource]:
    """The frame-source class of ``backend``, importing its module (and SDK) now."""
    if backend not in BACKENDS:
        raise ConfigError(f"unknown camera backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    module_name, cls = BACKENDS[backend]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        if exc.name == module_name or not exc.name:
            raise ConfigError(f"camera backend {backend!r} is not available in this sovkit build") from exc
        raise missing_sdk(backend, exc.name) from exc
    return getattr(module, cls)  # type: ignore[no-any-return]


def make_source(name: str, config: CameraConfig) -> FrameSource:
    """Instantiate the configured backend for the camera called ``name``."""
    return source_class(config.backend)(name, config)  # type: ignore[call-arg]


def host_from_realtime(realtime_ns: int) -> int:
    """A CLOCK_REALTIME reading (ZED SDK stamps) -> host timeline (ignores NTP steps since start)."""
    return realtime_ns - (time.time_ns() - now_ns())
