"""Message definitions (ROS 2 ``.msg`` text shipped in ``msg/``) and generic CDR codecs.

``msgdef("sensor_msgs/msg/Imu")`` returns the definition with its dependencies appended the
way ROS 2 bags and MCAP ``ros2msg`` schemas store them, so Foxglove and ``ros2 bag`` read
our logs without any package installed.
"""

from __future__ import annotations

from collections.abc import Callable
from functools import cache
from importlib import resources
from typing import Any

from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from sovkit.errors import SchemaError

PRIMITIVES = frozenset(
    {
        *("bool", "byte", "char", "float32", "float64", "string", "wstring"),
        *("int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64"),
    }
)
SEPARATOR = "=" * 80


def _split(name: str) -> tuple[str, str]:
    """'sensor_msgs/msg/Imu' or 'sensor_msgs/Imu' -> ('sensor_msgs', 'Imu')."""
    parts = name.split("/")
    if len(parts) == 3 and parts[1] == "msg":
        return parts[0], parts[2]
    if len(parts) == 2:
        return parts[0], parts[1]
    raise SchemaError(f"{name!r} is not a message type name like 'sensor_msgs/msg/Imu'")


@cache
def msg_text(name: str) -> str:
    """The bare ``.msg`` text of one type."""
    package, short = _split(name)
    path = resources.files("sovkit.schemas") / "msg" / package / f"{short}.msg"
    try:
        return path.read_text(encoding="utf-8")
    except FileNotFoundError as exc:
        raise SchemaError(f"no message definition for {name!r} in sovkit/schemas/msg") from exc


def _dependencies(name: str) -> list[str]:
    package, _ = _split(name)
    deps: list[str] = []
    for raw in msg_text(name).splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        if "=" in line:
            continue  # constant
        field_type = line.split()[0]
        base = field_type.split("[", 1)[0].split("<", 1)[0]
        if base in PRIMITIVES:
            continue
        if base == "Header":
            base = "std_msgs/Header"
        full = base if "/" in base else f"{package}/{base}"
        deps.append(full)
    return deps


@cache
def msgdef(name: str) -> str:
    """Full ``ros2msg`` schema text of ``name``: its text plus every dependency once."""
    seen: list[str] = []

    def visit(type_name: str) -> None:
        for dep in _dependencies(type_name):
            key = "/".join(_split(dep))
            if key not in seen:
                seen.append(key)
                visit(key)

    visit(name)
    parts = [msg_text(name).rstrip("\n")]
    for dep in seen:
        parts.append(f"{SEPARATOR}\nMSG: {dep}\n{msg_text(dep).rstrip(chr(10))}")
    return "\n".join(parts) + "\n"


@cache
def encoder(name: str) -> Callable[[Any], bytes]:
    """mcap-ros2-support's generic CDR encoder for ``name`` (dicts or objects in)."""
    return serialize_dynamic(name, msgdef(name))[name]  # type: ignore[no-any-return]


@cache
def decoder(name: str) -> Callable[[bytes], Any]:
    """mcap-ros2-support's generic CDR decoder for ``name``."""
    return generate_dynamic(name, msgdef(name))[name]  # type: ignore[no-any-return]


def stamp(ns: int) -> dict[str, int]:
    """A ``builtin_interfaces/Time`` dict from integer ns."""
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def header(ns: int, frame_id: str) -> dict[str, Any]:
    """A ``std_msgs/Header`` dict."""
    return {"stamp": stamp(ns), "frame_id": frame_id}
