"""The rig file of the simulated devices (what `sov fake rig` writes and `sov simulate` records as)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from sovkit.configtools import to_dict
from sovkit.sim.scenario import Scenario


def sim_rig(
    scenario: Scenario, ports: Mapping[str, str], scenario_path: str, *, can_interface: str = "slcan"
) -> dict[str, Any]:
    """Rig data (for YAML) with one device per simulated sensor.

    ``ports`` maps device names to the port (serial) or channel (CAN) where the fake sits;
    the camera is ``backend: fake`` rendering ``scenario_path`` itself.
    """
    devices: dict[str, Any] = {}
    for tire in scenario.tires:
        port = ports.get(tire.device, f"sim://{tire.device}")
        if tire.link == "can":
            devices[tire.device] = {
                "kind": "tire-can", "interface": can_interface, "channel": port, "wheel": tire.wheel,
                "rate": tire.rate,
            }
        else:
            devices[tire.device] = {
                "kind": "tire-serial", "port": port, "baud": 921600, "format": "frame-v1",
                "wheel": tire.wheel, "rate": tire.rate,
            }
    g, cam = scenario.gnss, scenario.camera
    devices[g.device] = {"kind": "nmea-serial", "port": ports.get(g.device, f"sim://{g.device}"), "baud": g.baud}
    devices[cam.device] = {
        "kind": "camera", "backend": "fake", "device": f"sim:{scenario_path}",
        "width": cam.width, "height": cam.height, "fps": cam.fps,
    }
    return {
        "rig": f"sim-{scenario.scenario}",
        "vehicle": "simulated",
        "notes": f"simulated rig of scenario {scenario.scenario!r} (seed {scenario.seed})",
        "output": {"compression": "zstd"},
        "devices": devices,
        "geometry": to_dict(scenario.geometry),
    }
