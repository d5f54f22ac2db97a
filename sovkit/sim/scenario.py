"""A simulated drive described in one YAML file: route, speed profile, vehicle and sensors.

``load_scenario(path)`` validates the file with :func:`sovkit.configtools.build`, so a bad
field is reported with its path (``speed[2].to``) and what is allowed there. Without a path
the packaged ``default`` scenario is used. Every simulator module takes a :class:`Scenario`;
nothing else is configured anywhere. See docs/simulator.md for the meaning of each field.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import yaml

from sovkit.acquisition.config import CameraMount, Geometry, Point
from sovkit.configtools import build, read_yaml, to_dict
from sovkit.errors import ConfigError

RoadType = Literal["asphalt", "cement", "brick", "dirt", "gravel", "muddy"]
Lighting = Literal["day", "night"]
FixMode = Literal["rtk-fixed", "rtk-float", "single", "none"]
ROAD_TYPES: tuple[str, ...] = ("asphalt", "cement", "brick", "dirt", "gravel", "muddy")
ISO_CLASSES = ("A", "B", "C", "D", "E", "F", "G", "H")


@dataclass(frozen=True)
class Segment:
    """One stretch of road: type, length (m), lighting, optional ISO class and curvature."""

    road: RoadType
    length: float
    lighting: Lighting = "day"
    iso_class: str | None = None  # A..H, or e.g. "A-B" for the geometric mean; None: by road type
    turn_deg: float = 0.0  # heading change over the segment (left positive), constant curvature
    potholes_per_km: float = 0.0  # random potholes, half of them in the instrumented wheel's track

    def __post_init__(self) -> None:
        if not 5.0 <= self.length <= 100_000.0:
            raise ValueError(f"length {self.length}: expected 5..100000 m")
        if self.iso_class is not None:
            parts = self.iso_class.split("-")
            if not 1 <= len(parts) <= 2 or any(p not in ISO_CLASSES for p in parts):
                raise ValueError(f"iso_class {self.iso_class!r}: expected A..H or a range such as 'A-B'")
        if abs(self.turn_deg) > 360.0 * self.length / 20.0:
            raise ValueError(f"turn_deg {self.turn_deg}: tighter than a 20 m circle per 360°")
        if self.potholes_per_km < 0:
            raise ValueError("potholes_per_km must be >= 0")


@dataclass(frozen=True)
class Event:
    """A discrete pothole or bump at route distance ``at`` (m, repeats every lap)."""

    kind: Literal["pothole", "bump"]
    at: float
    y: float = 0.0  # lateral centre (m, left positive) for potholes; bumps span the road
    depth: float = 0.04  # pothole depth (m)
    height: float = 0.07  # bump height (m)
    length: float = 0.6  # along the road (m)
    width: float = 0.8  # across the road (m, potholes)

    def __post_init__(self) -> None:
        if self.at < 0 or not 0.05 <= self.length <= 10.0 or not 0.05 <= self.width <= 10.0:
            raise ValueError("event: at >= 0, length and width 0.05..10 m")
        if not 0.0 < self.depth <= 0.3 or not 0.0 < self.height <= 0.3:
            raise ValueError("event: depth and height 0..0.3 m")


@dataclass(frozen=True)
class Phase:
    """One phase of the speed profile (speeds in m/s, accelerations in m/s², times in s).

    ``accelerate`` to ``to`` at ``accel``; ``brake`` to ``to`` (default 0) at ``decel``;
    ``cruise`` at the current speed for ``duration`` or ``distance``; ``stop``: brake to 0
    and stand for ``duration``; ``creep``: ramp to ``speed`` and hold it for ``duration``.
    """

    phase: Literal["accelerate", "cruise", "brake", "stop", "creep"]
    to: float | None = None
    accel: float = 1.5
    decel: float = 2.5
    duration: float | None = None
    distance: float | None = None
    speed: float = 1.0

    def __post_init__(self) -> None:
        if self.to is not None and not 0.0 <= self.to <= 45.0:
            raise ValueError(f"to {self.to}: expected 0..45 m/s")
        if not 0.05 <= self.accel <= 6.0 or not 0.05 <= self.decel <= 9.0:
            raise ValueError("accel 0.05..6 and decel 0.05..9 m/s²")
        if self.duration is not None and not 0.0 < self.duration <= 86_400.0:
            raise ValueError(f"duration {self.duration}: expected 0..86400 s")
        if self.distance is not None and not 0.0 < self.distance <= 1e6:
            raise ValueError(f"distance {self.distance}: expected > 0 m")
        if not 0.05 <= self.speed <= 5.0:
            raise ValueError(f"speed {self.speed}: creeping is 0.05..5 m/s")
        if self.phase == "accelerate" and self.to is None:
            raise ValueError("accelerate needs 'to' (target speed, m/s)")
        if self.phase == "cruise" and (self.duration is None) == (self.distance is None):
            raise ValueError("cruise needs exactly one of 'duration' or 'distance'")
        if self.phase in ("stop", "creep") and self.duration is None:
            raise ValueError(f"{self.phase} needs 'duration' (s)")


@dataclass(frozen=True)
class Vehicle:
    """Quarter car of the instrumented corner and the tire (SI units)."""

    sprung_mass: float = 380.0  # kg per front corner of a 1.6 t compact EV
    unsprung_mass: float = 42.0  # wheel, tire, hub, brake, half the arms
    spring_rate: float = 26_000.0  # N/m at the wheel
    damping: float = 2_100.0  # N s/m at the wheel (damping ratio ~0.33)
    tire_rate: float = 230_000.0  # N/m vertical tire stiffness
    wheel_radius: float = 0.30  # effective rolling radius R_e (m)
    liner_radius: float = 0.285  # radius of the sensor on the inner liner (m)
    patch_length: float = 0.12  # static contact patch length (m)
    # the wheel's turning against the road (the tire as a wheel encoder; docs/simulator.md)
    slip_per_accel: float = 0.005  # longitudinal slip per m/s² of acceleration (driven/braked wheel)
    radius_speed: float = 1.5e-6  # R_e grows by this x v² (1/(m/s)²): +0.06 % at 20 m/s
    radius_load: float = 0.33  # R_e shrinks by this x the dynamic tire deflection (force / tire_rate)

    def __post_init__(self) -> None:
        values = dataclasses.astuple(self)[:8]
        if any(v <= 0 for v in values):
            raise ValueError("vehicle values must be positive")
        if not 0 <= self.slip_per_accel <= 0.02 or not 0 <= self.radius_speed <= 1e-5 or not 0 <= self.radius_load <= 1:
            raise ValueError("slip_per_accel 0..0.02 s²/m, radius_speed 0..1e-5 s²/m², radius_load 0..1")
        if not 0.5 * self.wheel_radius < self.liner_radius <= self.wheel_radius:
            raise ValueError("liner_radius must lie between 0.5 and 1 wheel_radius")
        if not 0.02 <= self.patch_length <= 0.4:
            raise ValueError("patch_length: expected 0.02..0.4 m")


@dataclass(frozen=True)
class TireClock:
    """The tire MCU's counter: start value, drift and an optional reboot."""

    counter_start_us: int = 0
    drift_ppm: float = 40.0
    reset_at: float | None = None  # scenario seconds: the MCU reboots (counter and seq restart)
    reset_gap: float = 0.3  # seconds without samples while it reboots

    def __post_init__(self) -> None:
        if not 0 <= self.counter_start_us < 1 << 32 or abs(self.drift_ppm) > 1000:
            raise ValueError("counter_start_us is a u32; |drift_ppm| <= 1000")


@dataclass(frozen=True)
class Latency:
    """Receive latency of a link: base + uniform jitter + rare exponential spikes (ms)."""

    base_ms: float = 0.3
    jitter_ms: float = 1.0
    spike_prob: float = 0.005
    spike_ms: float = 5.0

    def __post_init__(self) -> None:
        if min(self.base_ms, self.jitter_ms, self.spike_ms) < 0 or not 0 <= self.spike_prob <= 1:
            raise ValueError("latencies must be >= 0 and spike_prob 0..1")


@dataclass(frozen=True)
class Tire:
    """One instrumented tire: which wheel, sample rate, sensor imperfections, MCU clock."""

    wheel: str = "fr"
    device: str = "tire_fr"  # rig device name
    link: Literal["serial", "can"] = "serial"  # frame-v1 over a serial port, or the tire DBC over CAN
    rate: float = 500.0
    frame_samples: int = 5
    bandwidth_hz: float = 200.0  # ADXL375 output filter (ODR 400 Hz: BW 200 Hz)
    noise_g: float = 0.05  # white sensor noise, rms per axis
    tread_noise_g: float = 0.3  # tread vibration in the sensor band, rms at 10 m/s on class A
    synth_rate: float = 10_000.0  # internal synthesis rate before filtering and sampling
    phase_deg: float = 0.0  # sensor angle from the contact point at distance 0
    mount: Literal["liner", "knuckle"] = "liner"  # knuckle: a sensor not in the tire (it does not turn)
    full_scale_g: float = 200.0  # ADXL375: ±200 g; smaller ranges saturate
    clock: TireClock = field(default_factory=TireClock)
    latency: Latency = field(default_factory=Latency)

    def __post_init__(self) -> None:
        if not self.wheel.isidentifier() or not self.device.isidentifier():
            raise ValueError("wheel and device must be short identifiers such as fr, tire_fr")
        if not 50.0 <= self.rate <= 3200.0:
            raise ValueError(f"rate {self.rate}: expected 50..3200 Hz")
        if not 1 <= self.frame_samples <= 64:
            raise ValueError("frame_samples: 1..64 (frame-v1)")
        if not self.synth_rate >= 8 * self.rate or not 0 < self.bandwidth_hz < self.rate / 2 + 1e-9:
            raise ValueError("need synth_rate >= 8 rate and 0 < bandwidth_hz <= rate/2")
        if self.noise_g < 0 or self.tread_noise_g < 0:
            raise ValueError("noise levels must be >= 0")
        if not 0.1 <= self.full_scale_g <= 200.0:
            raise ValueError(f"full_scale_g {self.full_scale_g}: expected 0.1..200 (the ADXL375 reads ±200 g)")


@dataclass(frozen=True)
class Origin:
    """WGS84 position of the route's start (degrees, metres above the ellipsoid)."""

    lat: float = 31.2834
    lon: float = 121.2145
    alt: float = 12.0

    def __post_init__(self) -> None:
        if not -85 <= self.lat <= 85 or not -180 <= self.lon <= 180:
            raise ValueError("lat -85..85, lon -180..180")


@dataclass(frozen=True)
class FixInterval:
    """From ``start`` to ``end`` (scenario s) the receiver reports ``fix`` instead of RTK fixed."""

    start: float
    end: float
    fix: FixMode

    def __post_init__(self) -> None:
        if not 0 <= self.start < self.end:
            raise ValueError("need 0 <= start < end")


@dataclass(frozen=True)
class Gnss:
    """The RTK receiver: rate, where the route starts, quality changes, link."""

    device: str = "gnss"
    rate: float = 20.0
    origin: Origin = field(default_factory=Origin)
    heading_deg: float = 90.0  # initial course, clockwise from north
    quality: list[FixInterval] = field(default_factory=list)
    latency_ms: float = 25.0  # epoch time -> first byte leaves the receiver
    jitter_ms: float = 4.0
    baud: int = 115200

    def __post_init__(self) -> None:
        if self.rate not in (1.0, 2.0, 5.0, 10.0, 20.0, 25.0, 50.0):
            raise ValueError(f"rate {self.rate}: expected one of 1, 2, 5, 10, 20, 25, 50 Hz")
        if self.latency_ms < 0 or self.jitter_ms < 0 or self.baud < 1200:
            raise ValueError("latency and jitter >= 0, baud >= 1200")


@dataclass(frozen=True)
class Camera:
    """The camera: resolution, rate, field of view, JPEG quality, link latency."""

    name: str = "front"
    device: str = "front"
    width: int = 1280
    height: int = 720
    fps: float = 30.0
    hfov_deg: float = 102.0  # ZED 2: 110° diagonal
    max_distance: float = 40.0  # rendered ground range (m); beyond: haze
    lane_markings: bool = True
    jpeg_quality: int = 85
    latency_ms: float = 30.0  # exposure -> frame received
    jitter_ms: float = 3.0

    def __post_init__(self) -> None:
        if not 16 <= self.width <= 4096 or not 16 <= self.height <= 4096:
            raise ValueError("width and height: 16..4096 px")
        if not 1.0 <= self.fps <= 120.0 or not 20.0 <= self.hfov_deg <= 150.0:
            raise ValueError("fps 1..120, hfov_deg 20..150")
        if not 5.0 <= self.max_distance <= 200.0 or not 10 <= self.jpeg_quality <= 100:
            raise ValueError("max_distance 5..200 m, jpeg_quality 10..100")


def _default_geometry() -> Geometry:
    return Geometry(
        gnss_antenna=Point(0.0, 0.0),
        cameras={"front": CameraMount(x=1.9, y=0.0, height=1.35, pitch_deg=30.0)},
        wheels={"fr": Point(1.35, -0.78), "fl": Point(1.35, 0.78)},
    )


@dataclass(frozen=True)
class Scenario:
    """A whole simulated drive."""

    scenario: str
    route: list[Segment]
    speed: list[Phase]
    seed: int = 0
    t0_ns: int | None = None  # host time of scenario t = 0 (set by `sov fake rig`); None: start time
    events: list[Event] = field(default_factory=list)
    vehicle: Vehicle = field(default_factory=Vehicle)
    tires: list[Tire] = field(default_factory=lambda: [Tire()])
    gnss: Gnss = field(default_factory=Gnss)
    camera: Camera = field(default_factory=Camera)
    geometry: Geometry = field(default_factory=_default_geometry)
    description: str = ""

    def __post_init__(self) -> None:
        if not self.route:
            raise ValueError("route: at least one segment")
        if not self.speed:
            raise ValueError("speed: at least one phase")
        for tire in self.tires:
            if tire.wheel not in self.geometry.wheels:
                raise ValueError(f"tire wheel {tire.wheel!r} has no position in geometry.wheels")
        if self.camera.name not in self.geometry.cameras:
            raise ValueError(f"camera {self.camera.name!r} has no mount in geometry.cameras")
        names = [t.device for t in self.tires] + [self.gnss.device, self.camera.device]
        if len(set(names)) != len(names):
            raise ValueError(f"device names must be unique, got {names}")

    @property
    def route_length(self) -> float:
        """Length of one lap of the route (m)."""
        return float(sum(s.length for s in self.route))


def parse_scenario(data: Any, source: str = "<scenario>") -> Scenario:
    """Validate parsed YAML into a Scenario."""
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: expected a mapping at the top, got {type(data).__name__}")
    return build(Scenario, data)


def packaged_scenario(name: str = "default") -> Path:
    """Path of a scenario shipped with sovkit (``default``, ``night``, ``stop-and-go``...)."""
    path = Path(str(resources.files("sovkit.sim") / "scenarios" / f"{name}.yaml"))
    if not path.exists():
        names = sorted(p.stem for p in path.parent.glob("*.yaml"))
        raise ConfigError(f"no packaged scenario named {name!r}; packaged: {', '.join(names)}")
    return path


def load_scenario(path: str | Path | None = None) -> tuple[Scenario, str]:
    """Load and validate a scenario file (None: the packaged default); returns it and its text."""
    p = packaged_scenario() if path is None else Path(path)
    data, text = read_yaml(p, "scenario file")
    try:
        return parse_scenario(data, str(p)), text
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def scenario_yaml(scenario: Scenario) -> str:
    """The scenario as YAML text (every field spelled out), e.g. with ``t0_ns`` filled in."""
    return yaml.safe_dump(to_dict(scenario), sort_keys=False)
