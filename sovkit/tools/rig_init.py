"""``sov rig init``: a starting rig file from what :func:`sovkit.tools.devices.scan` found.

Every device gets a comment saying what it was recognised as and which choices are
guesses; the text is validated with :func:`sovkit.acquisition.config.parse_rig` before it
is written, so what comes out always loads.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sovkit.acquisition.config import RigConfig, parse_rig
from sovkit.errors import ConfigError
from sovkit.tools.devices import Inventory

WHEELS = ("fr", "fl", "rr", "rl")


@dataclass
class _Device:
    name: str
    comment: str
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass
class _Plan:
    devices: list[_Device] = field(default_factory=list)
    wheels: list[str] = field(default_factory=list)

    def name(self, base: str) -> str:
        taken = {d.name for d in self.devices}
        n, name = 1, base
        while name in taken:
            n += 1
            name = f"{base}{n}"
        return name

    def wheel(self, hint: str = "") -> str:
        w = hint if hint in WHEELS and hint not in self.wheels else next(x for x in WHEELS if x not in self.wheels)
        self.wheels.append(w)
        return w

    def has(self, kind: str) -> bool:
        return any(d.fields["kind"] == kind for d in self.devices)

    def add(self, base: str, comment: str, **fields: Any) -> None:
        self.devices.append(_Device(self.name(base), comment, fields))


def _wheel_hint(name: str) -> str:
    tail = name.rsplit("_", 1)[-1].lower()
    return tail if tail in WHEELS else ""


def _plan(inv: Inventory) -> _Plan:
    plan = _Plan()
    for p in inv.ptys:
        if not p.alive:
            continue
        base = Path(p.link).name
        low = base.lower()
        if "gnss" in low or "gps" in low:
            plan.add(
                base,
                f"pty of a running fake ({p.target}); GNSS guessed from the link name",
                kind="nmea-serial",
                port=p.link,
            )
        elif "can" in low:
            plan.add(
                base,
                f"pty of a running fake slcan adapter ({p.target}); guessed from the link name",
                kind="tire-can",
                interface="slcan",
                channel=p.link,
                wheel=plan.wheel(_wheel_hint(base)),
            )
        else:
            plan.add(
                base,
                f"pty of a running fake ({p.target}); tire (frame-v1) guessed",
                kind="tire-serial",
                port=p.link,
                format="frame-v1",
                wheel=plan.wheel(_wheel_hint(base)),
            )
    for s in inv.serial:
        if s.vid is None:
            continue  # built-in UARTs: nothing tells what is behind them
        port = s.by_id or s.device
        what = s.known or s.description or f"{s.vid:04x}:{s.pid or 0:04x}"
        if s.role == "gnss":
            plan.add("gnss", f"{what}", kind="nmea-serial", port=port, baud=115200)
        elif s.role == "can-slcan":
            plan.add(
                "tire_can",
                f"{what}; slcan",
                kind="tire-can",
                interface="slcan",
                channel=port,
                wheel=plan.wheel(),
                bitrate=500000,
            )
        elif s.role in ("mcu", "serial-bridge", ""):
            if not plan.has("tire-serial"):
                plan.add(
                    "tire_fr",
                    f"{what}; GUESS: the tire MCU (frame-v1, 921600 baud)",
                    kind="tire-serial",
                    port=port,
                    baud=921600,
                    format="frame-v1",
                    wheel=plan.wheel("fr"),
                )
            elif not plan.has("nmea-serial"):
                plan.add(
                    "gnss",
                    f"{what}; GUESS: a GNSS receiver behind a USB-serial bridge",
                    kind="nmea-serial",
                    port=port,
                    baud=115200,
                )
    for i, u in enumerate(d for d in inv.usb if d.role == "can-gs_usb"):
        plan.add(
            "tire_can",
            f"{u.known} (bus {u.bus}, address {u.address}); wheel is a GUESS",
            kind="tire-can",
            interface="gs_usb",
            channel=str(i),
            wheel=plan.wheel(),
            bitrate=500000,
        )
    for c in inv.can:
        plan.add(
            f"tire_{c.name}",
            f"socketcan {c.kind} link {c.name} ({c.state}); GUESS: the tire MCU's bus",
            kind="tire-can",
            interface="socketcan",
            channel=c.name,
            wheel=plan.wheel(),
            bitrate=c.bitrate or 500000,
        )
    zed_usb = [u for u in inv.usb if u.role == "camera-zed"]
    zed_video = [v for v in inv.video if v.usb_id.startswith("2b03:")]
    if zed_usb or zed_video:
        dev = zed_video[0].device if zed_video else "auto"
        plan.add(
            "front",
            "Stereolabs ZED (left eye recorded); check the resolution your model supports",
            kind="camera",
            backend="zed",
            device=dev,
            width=1280,
            height=720,
            fps=30,
        )
    for u in (d for d in inv.usb if d.role == "camera-oak"):
        plan.add("front", f"{u.known}", kind="camera", backend="oak", device="auto", width=1280, height=720, fps=30)
    for v in inv.video:
        if v.usb_id.startswith("2b03:") or v.capture is False:
            continue
        mjpeg = next((f for f in v.formats if f.fourcc == "MJPG"), None)
        size = next((s for s in (mjpeg.sizes if mjpeg else []) if "-" not in s), "1280x720")
        w, h = (int(x) for x in size.split("x"))
        plan.add(
            "front",
            f"UVC camera {v.name!r}" + ("" if mjpeg else "; no MJPEG seen, size is a GUESS"),
            kind="camera",
            backend="uvc",
            device=v.device,
            width=w,
            height=h,
            fps=30,
        )
    return plan


def rig_text(inv: Inventory, name: str = "my-rig") -> tuple[str, RigConfig]:
    """The rig file as YAML text with comments, and its parsed config (which proves it loads)."""
    plan = _plan(inv)
    if not plan.devices:
        raise ConfigError(
            "no usable devices found (see `sov devices`); plug them in, or start fakes and pass --scan DIR"
        )
    lines = [
        "# Written by `sov rig init` from the devices found; review every line marked GUESS.",
        "# Reference: docs/architecture.md (Rig config) and the rigs in sovkit/acquisition/rigs/.",
        f"rig: {json.dumps(name)}",
        "output:",
        "  compression: zstd",
        "devices:",
    ]
    for d in plan.devices:
        lines += [f"  {d.name}:  # {d.comment}"]
        lines += [f"    {k}: {json.dumps(v)}" for k, v in d.fields.items()]
    wheels = {w: {"x": 1.35, "y": -0.78 if w.endswith("r") else 0.78} for w in plan.wheels}
    lines += [
        "geometry:  # GUESS: measure these (metres from the GNSS antenna, x forward, y left)",
        "  gnss_antenna: {x: 0.0, y: 0.0}",
    ]
    cams = [d.name for d in plan.devices if d.fields["kind"] == "camera"]
    if cams:
        lines.append("  cameras: {" + ", ".join(f"{c}: {{x: 1.9, height: 1.35, pitch_deg: 12}}" for c in cams) + "}")
    if wheels:
        lines.append("  wheels: {" + ", ".join(f"{w}: {{x: {v['x']}, y: {v['y']}}}" for w, v in wheels.items()) + "}")
    text = "\n".join(lines) + "\n"
    return text, parse_rig(yaml.safe_load(text), "<sov rig init>")
