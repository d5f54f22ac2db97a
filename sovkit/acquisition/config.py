"""The rig file: one YAML that describes devices, output and geometry, validated on load."""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from sovkit.configtools import build, env_fields, read_yaml
from sovkit.drivers.registry import DEVICE_KINDS, config_class
from sovkit.errors import ConfigError


@dataclass(frozen=True)
class OutputConfig:
    """How logs are written."""

    compression: Literal["zstd", "lz4", "none"] = "zstd"
    chunk_size: int = 1 << 20  # bytes of messages per MCAP chunk (closed on size or on time)
    flush_seconds: float = 0.5  # raw data is on disk (chunk closed, fsynced) within this long
    directory: str = "."  # where `sov record` puts logs when --out is a bare name
    queue_bytes: int = 256 << 20  # writer queue bound; past it camera frames, then decoded topics are shed
    min_free_bytes: int = 2 << 30  # free-space floor of the output file system: finish and stop before it
    warn_minutes: float = 10.0  # warn when the disk reaches the floor in less than this at the current rate
    split_bytes: int = 0  # start a new part past this size (0: never)
    split_seconds: float = 0.0  # start a new part after this long (0: never)
    write_delay: float = 0.0  # test hook: seconds of artificial delay per written message (a slow disk)
    fsync_delays: list[float] = field(default_factory=list)  # test hook: extra s of fsync 1, 2, ..

    def __post_init__(self) -> None:
        if not 0.05 <= self.flush_seconds <= 60:
            raise ValueError(f"flush_seconds {self.flush_seconds}: expected 0.05..60")
        if self.queue_bytes < 1 << 20:
            raise ValueError(f"queue_bytes {self.queue_bytes}: expected >= 1048576 (1 MiB)")
        if self.min_free_bytes < 0 or self.split_bytes < 0 or self.split_seconds < 0 or self.write_delay < 0:
            raise ValueError("min_free_bytes, split_bytes, split_seconds and write_delay must be >= 0")
        if any(d < 0 for d in self.fsync_delays):
            raise ValueError(f"fsync_delays {list(self.fsync_delays)}: expected seconds >= 0")
        if 0 < self.split_bytes < 1 << 16:
            raise ValueError(f"split_bytes {self.split_bytes}: expected 0 (never) or >= 65536")
        if 0 < self.split_seconds < 1:
            raise ValueError(f"split_seconds {self.split_seconds}: expected 0 (never) or >= 1")

    @property
    def splits(self) -> bool:
        """Whether logs are written as a session of parts."""
        return bool(self.split_bytes or self.split_seconds)


ROAD_TYPES = ("asphalt", "cement", "brick", "dirt", "gravel", "muddy")  # the paper's, as in sim.scenario


@dataclass(frozen=True)
class LabelsConfig:
    """Labels of a drive: the start values and the road types keys 1-6 select."""

    road_types: list[str] = field(default_factory=lambda: list(ROAD_TYPES))
    road_type: str = ""  # at start ("" = unknown until a key is pressed)
    lighting: Literal["", "day", "night"] = "day"

    def __post_init__(self) -> None:
        if not 1 <= len(self.road_types) <= 9:
            raise ValueError(f"road_types: expected 1..9 names, got {len(self.road_types)}")
        if self.road_type and self.road_type not in self.road_types:
            raise ValueError(f"road_type {self.road_type!r}: not one of {', '.join(self.road_types)}")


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
    labels: LabelsConfig = field(default_factory=LabelsConfig)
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


def check_environment(rig: RigConfig) -> None:
    """ConfigError naming the first ``*_env`` variable of the rig (``ntrip.password_env``) that is not set.

    Checked before a recording starts: found later, inside the NTRIP thread, it meant a
    whole drive without corrections.
    """
    for path, variable in env_fields(rig):
        if variable not in os.environ:
            raise ConfigError(f"{path}: environment variable {variable} is not set (export it before recording)")


def packaged_rig(name: str) -> Path:
    """Path of a rig file shipped with sovkit (``sim-tire``, ``default``)."""
    path = Path(str(resources.files("sovkit.acquisition") / "rigs" / f"{name}.yaml"))
    if not path.exists():
        raise ConfigError(f"no packaged rig named {name!r}")
    return path
