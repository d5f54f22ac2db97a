"""gs_usb (candleLight / CANable) as a tire-can interface, without the adapter: config, bus kwargs, errors."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import pytest
import yaml

from sovkit.acquisition.config import parse_rig
from sovkit.drivers.links.can import CanLink, bus_kwargs
from sovkit.errors import ConfigError, DeviceError
from tests.conftest import sov_cmd


def rig(**device: Any) -> dict[str, Any]:
    dev = {"kind": "tire-can", "interface": "gs_usb", "channel": "0", "wheel": "fl", "bitrate": 1_000_000, **device}
    return {"rig": "gs", "devices": {"tire_can": dev}}


def test_rig_validates_and_python_can_gets_the_adapter_index_or_address() -> None:
    cfg = parse_rig(rig()).devices["tire_can"]
    assert (cfg.interface, cfg.channel, cfg.fd) == ("gs_usb", "0", False)
    kwargs = bus_kwargs(cfg.interface, cfg.channel, cfg.bitrate, fd=cfg.fd, options=cfg.options)
    assert kwargs == {"interface": "gs_usb", "channel": "0", "bitrate": 1_000_000, "index": 0}
    at = bus_kwargs("gs_usb", "3:17", 500_000, filters=[{"can_id": 0x375, "can_mask": 0x7FF}])
    assert at == {
        "interface": "gs_usb",
        "channel": "3:17",
        "bitrate": 500_000,
        "bus": 3,
        "address": 17,
        "can_filters": [{"can_id": 0x375, "can_mask": 0x7FF}],
    }
    # other interfaces are passed through as before (fd included)
    assert bus_kwargs("slcan", "/dev/ttyACM0", 500_000, fd=True) == {
        "interface": "slcan",
        "channel": "/dev/ttyACM0",
        "fd": True,
        "bitrate": 500_000,
    }


@pytest.mark.parametrize(
    ("device", "message"),
    [({"channel": "can0"}, "BUS:ADDRESS"), ({"fd": True, "dbc": None}, "no CAN FD")],
)
def test_bad_gs_usb_settings_name_the_field(device: dict[str, Any], message: str) -> None:
    with pytest.raises(ConfigError, match=message) as info:
        parse_rig(rig(**device))
    assert "devices.tire_can" in str(info.value)


def test_no_adapter_is_one_clear_error(tmp_path: Path) -> None:
    link = CanLink(interface="gs_usb", channel="0", name="tire_can", bitrate=500_000)
    with pytest.raises(DeviceError, match=r"tire_can: gs_usb adapter '0': ") as info:
        link.open()
    assert "\n" not in str(info.value)
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump(rig()))
    proc = subprocess.run(
        sov_cmd("record", str(path), "-o", str(tmp_path / "x.mcap"), "-d", "1"), capture_output=True, text=True
    )
    assert proc.returncode == 1
    assert proc.stderr.count("\n") == 1 and "gs_usb adapter" in proc.stderr and "Traceback" not in proc.stderr
