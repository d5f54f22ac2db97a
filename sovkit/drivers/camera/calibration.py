"""Camera calibration for ``camera_info``: from a ZED factory file, a ROS YAML or a device.

* ZED ``SN<serial>.conf`` (what Stereolabs serves per camera): INI sections
  ``[LEFT_CAM_<RES>]``/``[RIGHT_CAM_<RES>]`` with fx, fy, cx, cy, k1, k2, p1, p2, k3 and
  ``[STEREO] Baseline`` in mm. ``<RES>`` is 2K, FHD, HD or VGA.
* ROS ``camera_calibration`` YAML (``image_width``, ``camera_matrix.data``, ...), as written
  by ``ros2 run camera_calibration cameracalibrator`` and read by camera_info_manager.

Images are recorded as the sensor delivers them (unrectified), so ``R`` is the identity and
``P`` is ``[K | t]`` with ``t = -fx * baseline`` for the right eye of a stereo pair.
"""

from __future__ import annotations

import configparser
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sovkit.errors import ConfigError

ZED_SECTION = {(2208, 1242): "2K", (1920, 1080): "FHD", (1280, 720): "HD", (672, 376): "VGA"}
IDENTITY = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of one camera at one image size (ROS ``CameraInfo`` conventions)."""

    width: int
    height: int
    distortion_model: str = ""
    d: tuple[float, ...] = ()
    k: tuple[float, ...] = (0.0,) * 9  # all zero: uncalibrated
    r: tuple[float, ...] = IDENTITY
    p: tuple[float, ...] = (0.0,) * 12
    source: str = field(default="", compare=False)  # where it came from, for the log

    def message(self, frame_id: str) -> dict[str, Any]:
        """The ``sensor_msgs/msg/CameraInfo`` dict (stamp 0; the codec patches it)."""
        return {
            "header": {"stamp": {"sec": 0, "nanosec": 0}, "frame_id": frame_id},
            "height": self.height,
            "width": self.width,
            "distortion_model": self.distortion_model,
            "d": list(self.d),
            "k": list(self.k),
            "r": list(self.r),
            "p": list(self.p),
            "binning_x": 0,
            "binning_y": 0,
            "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False},
        }


def from_intrinsics(
    width: int,
    height: int,
    k: list[list[float]] | tuple[float, ...],
    d: list[float] | tuple[float, ...],
    *,
    model: str = "plumb_bob",
    tx: float = 0.0,
    source: str = "",
) -> CameraCalibration:
    """A calibration from a 3x3 camera matrix (nested or flat) and distortion coefficients."""
    flat = [float(v) for row in k for v in (row if isinstance(row, list | tuple) else [row])]
    if len(flat) != 9:
        raise ConfigError(f"{source or 'calibration'}: camera matrix needs 9 numbers, got {len(flat)}")
    fx, _, cx, _, fy, cy = flat[0], flat[1], flat[2], flat[3], flat[4], flat[5]
    p = (fx, 0.0, cx, tx, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0)
    return CameraCalibration(width, height, model, tuple(float(v) for v in d), tuple(flat), IDENTITY, p, source)


def load_zed_conf(path: str | Path, width: int, height: int, eye: str) -> CameraCalibration:
    """One eye (``left``/``right``) at ``width``x``height`` from a ZED ``SN*.conf`` file."""
    p = Path(path)
    res = ZED_SECTION.get((width, height))
    if res is None:
        raise ConfigError(
            f"{p}: no ZED calibration section for {width}x{height}; sizes: "
            + ", ".join(f"{w}x{h}" for w, h in ZED_SECTION)
        )
    ini = configparser.ConfigParser()
    try:
        with p.open(encoding="utf-8") as f:
            ini.read_file(f)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read calibration ({exc.strerror})") from exc
    except configparser.Error as exc:
        raise ConfigError(f"{p}: not a ZED calibration file: {exc}") from exc
    name = f"{eye.upper()}_CAM_{res}"
    if name not in ini:
        raise ConfigError(f"{p}: section [{name}] missing; sections: {', '.join(ini.sections())}")
    sec = ini[name]
    try:
        fx, fy, cx, cy = (float(sec[k]) for k in ("fx", "fy", "cx", "cy"))
        d = tuple(float(sec.get(k, "0")) for k in ("k1", "k2", "p1", "p2", "k3"))
        baseline_m = float(ini["STEREO"]["Baseline"]) / 1000.0 if "STEREO" in ini else 0.0
    except (KeyError, ValueError) as exc:
        raise ConfigError(f"{p}: [{name}]: bad or missing value ({exc})") from exc
    tx = -fx * baseline_m if eye == "right" else 0.0
    k = (fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0)
    return from_intrinsics(width, height, k, d, tx=tx, source=f"{p} [{name}]")


def _matrix(data: Any, key: str, size: int, where: str) -> tuple[float, ...]:
    node = data.get(key)
    values = node.get("data") if isinstance(node, dict) else node
    if not isinstance(values, list) or (size and len(values) != size):
        raise ConfigError(f"{where}: {key}: expected {size or 'a list of'} numbers, got {values!r}")
    try:
        return tuple(float(v) for v in values)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {key}: not numbers ({exc})") from exc


def load_ros_yaml(path: str | Path, width: int, height: int) -> CameraCalibration:
    """A ROS ``camera_calibration`` YAML; its image size must be the recorded one."""
    p = Path(path)
    try:
        data = yaml.safe_load(p.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read calibration ({exc.strerror})") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{p}: expected a ROS camera_info YAML mapping")
    size = (data.get("image_width"), data.get("image_height"))
    if size != (width, height):
        raise ConfigError(f"{p}: calibrated for {size[0]}x{size[1]}, camera records {width}x{height}")
    k = _matrix(data, "camera_matrix", 9, str(p))
    d = _matrix(data, "distortion_coefficients", 0, str(p))
    r = _matrix(data, "rectification_matrix", 9, str(p)) if "rectification_matrix" in data else IDENTITY
    proj = _matrix(data, "projection_matrix", 12, str(p)) if "projection_matrix" in data else None
    cal = from_intrinsics(width, height, k, d, model=str(data.get("distortion_model", "plumb_bob")), source=str(p))
    return CameraCalibration(width, height, cal.distortion_model, d, k, r, proj or cal.p, str(p))


def load_calibration(path: str | Path, width: int, height: int, eye: str = "left") -> CameraCalibration:
    """By suffix: ``.conf`` = ZED factory file, ``.yaml``/``.yml`` = ROS camera_info."""
    suffix = Path(path).suffix.lower()
    if suffix == ".conf":
        return load_zed_conf(path, width, height, eye)
    if suffix in (".yaml", ".yml"):
        return load_ros_yaml(path, width, height)
    raise ConfigError(f"{path}: unknown calibration format; expected a ZED .conf or a ROS .yaml file")


def uncalibrated(width: int, height: int) -> CameraCalibration:
    """The ROS convention for an unknown calibration: K all zero."""
    return CameraCalibration(width, height, source="none")
