"""The rig file: one YAML that describes devices, output and geometry, validated on load."""

from __future__ import annotations

from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from sovkit.configtools import build, read_yaml
from sovkit.drivers.registry import DEVICE_KINDS, config_class
from sovkit.errors import ConfigError


@dataclass(frozen=True)
class OutputConfig:
    """How logs are written."""

    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_size: int = 1 << 20  # bytes of messages per MCAP chunk (what a power cut can lose)
    flush_seconds: float = 1.0  # close the chunk and fsync at least this often
    directory: str = "."  # where `sov record` puts logs when --out is a bare name


@dataclass(frozen=True)
class Point:
    """A position in the vehicle frame (m): x forward from the reference point, y left."""

    x: float = 0.0
    y: float = 0.0


@dataclass(frozen=True)
class CameraMount:
    """A camera's position and pitch (down, degrees) in the vehicle frame."""

    x: float = 0.0
    y: float = 0.0
    height: float = 1.3
    pitch_deg: float = 12.0


@dataclass(frozen=True)
class Geometry:
    """Lever arms used by alignment."""

    gnss_antenna: Point = field(default_factory=Point)
    cameras: dict[str, CameraMount] = field(default_factory=dict)
    wheels: dict[str, Point] = field(default_factory=dict)


@dataclass(frozen=True)
class RigConfig:
    """A whole rig."""

    rig: str
    devices: dict[str, Any]
    output: OutputConfig = field(default_factory=OutputConfig)
    geometry: Geometry = field(default_factory=Geometry)
    operator: str = ""
    vehicle: str = ""
    notes: str = ""


def _build_devices(data: Any) -> dict[str, Any]:
    if not isinstance(data, dict) or not data:
        raise ConfigError("devices: expected a mapping of device names to devices, got " + repr(data))
    devices = {}
    for name, spec in data.items():
        path = f"devices.{name}"
        if not isinstance(spec, dict):
            raise ConfigError(f"{path}: expected a mapping with a 'kind', got {spec!r}")
        kind = spec.get("kind")
        if kind not in DEVICE_KINDS:
            raise ConfigError(f"{path}.kind: {kind!r} is not one of {', '.join(DEVICE_KINDS)}")
        devices[str(name)] = build(config_class(kind), spec, path)
    return devices


def parse_rig(data: Any, source: str = "<rig>") -> RigConfig:
    """Validate parsed YAML into a RigConfig."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top, got {type(data).__name__}")
    devices = _build_devices(data.get("devices"))
    rest = {k: v for k, v in data.items() if k != "devices"}
    rest["devices"] = {}
    rig = build(RigConfig, rest)
    return RigConfig(**{**rig.__dict__, "devices": devices})


def load_rig(path: str | Path) -> tuple[RigConfig, str]:
    """Load and validate a rig file; returns the config and the file's text."""
    p = Path(path)
    data, text = read_yaml(p, "rig file")
    try:
        return parse_rig(data, str(p)), text
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def packaged_rig(name: str) -> Path:
    """Path of a rig file shipped with sovkit (``sim-tire``, ``default``)."""
    path = Path(str(resources.files("sovkit.acquisition") / "rigs" / f"{name}.yaml"))
    if not path.exists():
        raise ConfigError(f"no packaged rig named {name!r}")
    return path
