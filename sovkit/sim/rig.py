"""The rig file of the simulated devices (what `sov fake rig` writes and `sov simulate` records as)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sovkit.configtools import to_dict
from sovkit.sim.devices import USB_BAUD
from sovkit.sim.scenario import Scenario

GGA_BYTES = 92  # a typical RTK GGA sentence with CRLF; the GNSS clock observes the first sentence


def link_calibration(scenario: Scenario, *, transfer: bool) -> dict[str, dict[str, float]]:
    """Fixed link delays of the simulated devices, as a real rig would calibrate them once.

    The clock models remove jitter but not a constant delay (it looks like a clock offset),
    so the rig states it: tire ``link_latency_us`` (base latency, plus the frame's transfer
    time when ``transfer``) and GNSS ``output_latency_ms`` (epoch -> first sentence received).
    """
    out: dict[str, dict[str, float]] = {}
    for tire in scenario.tires:
        frame_bytes = 14 + 6 * tire.frame_samples
        us = tire.latency.base_ms * 1000 + (frame_bytes * 10 / USB_BAUD * 1e6 if transfer else 0.0)
        out[tire.device] = {"link_latency_us": round(us, 1)} if tire.link == "serial" else {}
    g = scenario.gnss
    ms = g.latency_ms + (GGA_BYTES * 10 / g.baud * 1e3 if transfer else 0.0)
    out[g.device] = {"output_latency_ms": round(ms, 3)}
    return out


def sim_rig(
    scenario: Scenario,
    ports: Mapping[str, str],
    scenario_path: str,
    *,
    can_interface: str = "slcan",
    calibration: Mapping[str, Mapping[str, float]] | None = None,
) -> dict[str, Any]:
    """Rig data (for YAML) with one device per simulated sensor.

    ``ports`` maps device names to the port (serial) or channel (CAN) where the fake sits;
    the camera is ``backend: fake`` rendering ``scenario_path`` itself. ``calibration``
    adds per-device settings (see :func:`link_calibration`).
    """
    devices: dict[str, Any] = {}
    for tire in scenario.tires:
        port = ports.get(tire.device, f"sim://{tire.device}")
        if tire.link == "can":
            devices[tire.device] = {
                "kind": "tire-can",
                "interface": can_interface,
                "channel": port,
                "wheel": tire.wheel,
                "rate": tire.rate,
            }
        else:
            devices[tire.device] = {
                "kind": "tire-serial",
                "port": port,
                "baud": 921600,
                "format": "frame-v1",
                "wheel": tire.wheel,
                "rate": tire.rate,
            }
    g, cam = scenario.gnss, scenario.camera
    devices[g.device] = {"kind": "nmea-serial", "port": ports.get(g.device, f"sim://{g.device}"), "baud": g.baud}
    devices[cam.device] = {
        "kind": "camera",
        "backend": "fake",
        "device": f"sim:{scenario_path}",
        "width": cam.width,
        "height": cam.height,
        "fps": cam.fps,
    }
    for name, extra in (calibration or {}).items():
        if name in devices:
            devices[name].update(extra)
    return {
        "rig": f"sim-{scenario.scenario}",
        "vehicle": "simulated",
        "notes": f"simulated rig of scenario {scenario.scenario!r} (seed {scenario.seed})",
        "output": {"compression": "zstd"},
        "devices": devices,
        "geometry": to_dict(scenario.geometry),
    }
