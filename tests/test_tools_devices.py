"""`sov devices` and `sov rig init`: fake ptys appear, pyusb through a backend of its own kind, rigs load."""

from __future__ import annotations

import array
import errno
import json
import os
import subprocess
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import pytest
import usb.backend
import usb.core

from sovkit.acquisition.config import load_rig
from sovkit.tools.devices import Inventory, list_ptys, list_usb
from sovkit.tools.rig_init import rig_text
from sovkit.tools.v4l2 import list_video
from tests.conftest import sov_cmd

GET_DESCRIPTOR, DESC_STRING = 6, 3


class FakeUsbBackend(usb.backend.IBackend):  # type: ignore[misc]
    """A pyusb backend (the library's own extension point) with a fixed set of devices."""

    def __init__(self, devices: list[dict[str, Any]]) -> None:
        self.devices = devices

    def enumerate_devices(self) -> Any:
        return iter(range(len(self.devices)))

    def get_device_descriptor(self, dev: int) -> Any:
        d = self.devices[dev]
        return SimpleNamespace(
            bLength=18, bDescriptorType=1, bcdUSB=0x0200, bDeviceClass=0, bDeviceSubClass=0, bDeviceProtocol=0,
            bMaxPacketSize0=64, idVendor=d["vid"], idProduct=d["pid"], bcdDevice=0x0100,
            iManufacturer=1, iProduct=2, iSerialNumber=3, bNumConfigurations=1,
            address=dev + 2, bus=1, port_number=dev + 1, port_numbers=(dev + 1,), speed=3,
        )  # fmt: skip

    def open_device(self, dev: int) -> int:
        if self.devices[dev].get("denied"):
            raise usb.core.USBError("Access denied (insufficient permissions)", errno=errno.EACCES)
        return dev

    def close_device(self, dev_handle: int) -> None:
        pass

    def ctrl_transfer(  # noqa: PLR0917 (pyusb's signature; called positionally)
        self, dev_handle: int, request_type: int, request: int, value: int, index: int, data: Any, timeout: int
    ) -> int:
        assert request == GET_DESCRIPTOR and value >> 8 == DESC_STRING
        index = value & 0xFF
        if index == 0:
            raw = bytes([4, DESC_STRING, 0x09, 0x04])  # langid en-US
        else:
            text = self.devices[dev_handle]["strings"][index - 1].encode("utf-16-le")
            raw = bytes([2 + len(text), DESC_STRING]) + text
        n = min(len(raw), len(data))
        data[:n] = array.array("B", raw[:n])
        return n


DEVICES = [
    {"vid": 0x2B03, "pid": 0xF582, "strings": ["Stereolabs", "ZED 2", "SN28123456"]},
    {"vid": 0x03E7, "pid": 0x2485, "strings": ["Movidius Ltd.", "Movidius MyriadX", "03e72485"]},
    {"vid": 0x1D50, "pid": 0x606F, "strings": ["bytewerk", "candleLight USB to CAN adapter", "0034002F"]},
    {"vid": 0x1234, "pid": 0x5678, "strings": ["Acme", "Mouse", "1"], "denied": True},
]


def test_pyusb_listing_names_known_devices_and_reports_permissions() -> None:
    found, notes = list_usb(FakeUsbBackend(DEVICES))
    assert notes == []
    by_id = {(d.vid, d.pid): d for d in found}
    zed, oak, can, other = (by_id[(d["vid"], d["pid"])] for d in DEVICES)
    assert zed.known == "Stereolabs ZED 2 (UVC)" and zed.role == "camera-zed" and zed.serial_number == "SN28123456"
    assert oak.known.startswith("Luxonis OAK") and oak.role == "camera-oak" and oak.product == "Movidius MyriadX"
    assert can.role == "can-gs_usb" and "candleLight" in can.known and can.hint == "interface: gs_usb"
    assert can.product == "candleLight USB to CAN adapter" and can.access == "ok"
    assert other.known == "" and other.product == "" and "udev rule" in other.access and "1234" in other.access
    assert list_usb(FakeUsbBackend([])) == ([], [])


def test_rig_init_from_usb_and_fake_ptys_loads(tmp_path: Path) -> None:
    inv = Inventory()
    inv.usb, _ = list_usb(FakeUsbBackend(DEVICES))
    master, slave = os.openpty()
    (tmp_path / "tire_fl").symlink_to(os.ttyname(slave))
    (tmp_path / "gnss").symlink_to(os.ttyname(slave))
    (tmp_path / "stale").symlink_to("/dev/pts/999999")
    inv.ptys = list_ptys([tmp_path])
    assert [(Path(p.link).name, p.alive) for p in inv.ptys] == [("gnss", True), ("stale", False), ("tire_fl", True)]
    os.close(master)
    os.close(slave)
    text, rig = rig_text(inv, "bench")
    assert "GUESS" in text
    kinds = {name: (d.kind, getattr(d, "interface", getattr(d, "backend", ""))) for name, d in rig.devices.items()}
    assert kinds == {
        "gnss": ("nmea-serial", ""),
        "tire_fl": ("tire-serial", ""),
        "tire_can": ("tire-can", "gs_usb"),
        "front": ("camera", "zed"),
        "front2": ("camera", "oak"),
    }
    assert rig.devices["tire_fl"].wheel == "fl" and rig.devices["tire_can"].wheel == "fr"
    path = tmp_path / "rig.yaml"
    path.write_text(text)
    loaded, _ = load_rig(path)
    assert loaded.devices.keys() == rig.devices.keys() and set(loaded.geometry.wheels) == {"fl", "fr"}


def test_video_nodes_from_sysfs(tmp_path: Path) -> None:
    sysfs, dev = tmp_path / "sys", tmp_path / "dev"
    usbdev = tmp_path / "bus" / "1-2"
    (usbdev / "1-2:1.0").mkdir(parents=True)
    (usbdev / "idVendor").write_text("2b03\n")
    (usbdev / "idProduct").write_text("f582\n")
    (sysfs / "video0").mkdir(parents=True)
    (sysfs / "video0" / "name").write_text("ZED 2: ZED 2\n")
    (sysfs / "video0" / "device").symlink_to(usbdev / "1-2:1.0")
    dev.mkdir()
    (dev / "video0").write_text("")  # a plain file: opened, but the ioctls fail
    found, _ = list_video(sysfs, dev)
    assert [(v.device, v.name, v.usb_id) for v in found] == [(str(dev / "video0"), "ZED 2: ZED 2", "2b03:f582")]
    assert found[0].access.startswith("not a V4L2 device")


@pytest.mark.realtime
def test_devices_json_shows_running_fakes_and_rig_init_writes_a_rig(fake_tire: Any, tmp_path: Path) -> None:
    fake = fake_tire("--seconds", "30")
    proc = subprocess.run(sov_cmd("devices", "--json", "--scan", str(tmp_path)), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    inv = json.loads(proc.stdout)
    assert {"serial", "usb", "video", "can", "ptys", "notes"} <= inv.keys()
    pty = next(p for p in inv["ptys"] if p["link"] == str(fake.link))
    assert pty["alive"] and pty["target"].startswith("/dev/pts/")
    rig = tmp_path / "rig.yaml"
    args = ["rig", "init", "--scan", str(tmp_path), "--out", str(rig)]
    proc = subprocess.run(sov_cmd(*args), capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    cfg, _ = load_rig(rig)
    assert cfg.devices["tire_fr"].port == str(fake.link) and cfg.devices["tire_fr"].kind == "tire-serial"
    again = subprocess.run(sov_cmd(*args), capture_output=True, text=True)
    assert again.returncode == 1 and "exists already" in again.stderr and again.stderr.count("\n") == 1
