"""Device kinds by name -> (module, config class, driver class), imported lazily.

A kind's module is imported only when a rig uses it, so an optional SDK (depthai, pyzed,
python-can) is needed only by the rigs that name it. Add a kind by adding a row.
"""

from __future__ import annotations

import importlib
from typing import Any

from sovkit.errors import ConfigError

DEVICE_KINDS: dict[str, tuple[str, str, str]] = {
    "tire-serial": ("sovkit.drivers.tire.serial", "TireSerialConfig", "TireSerialDriver"),
    "tire-can": ("sovkit.drivers.tire.can", "TireCanConfig", "TireCanDriver"),
    "nmea-serial": ("sovkit.drivers.gnss.serial", "NmeaSerialConfig", "NmeaSerialDriver"),
    "camera": ("sovkit.drivers.camera", "CameraConfig", "CameraDriver"),
}


def _load(kind: str, attr_index: int) -> Any:
    if kind not in DEVICE_KINDS:
        raise ConfigError(f"unknown device kind {kind!r}; allowed: {', '.join(DEVICE_KINDS)}")
    module_name = DEVICE_KINDS[kind][0]
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        if exc.name == module_name:
            raise ConfigError(f"device kind {kind!r} is not available in this sovkit build") from exc
        raise ConfigError(
            f"device kind {kind!r} needs a package that is not installed ({exc.name}); "
            "install it with: pip install 'sovkit[can,gnss,camera]'"
        ) from exc
    return getattr(module, DEVICE_KINDS[kind][attr_index])


def config_class(kind: str) -> type[Any]:
    """The config dataclass of a device kind."""
    return _load(kind, 1)  # type: ignore[no-any-return]


def driver_class(kind: str) -> type[Any]:
    """The driver class of a device kind."""
    return _load(kind, 2)  # type: ignore[no-any-return]
