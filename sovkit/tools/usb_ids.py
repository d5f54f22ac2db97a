"""USB vendor/product IDs of the devices a sov rig uses, and what each one is.

Only public IDs (linux-usb.org usb.ids, the vendors' udev rules, python-can's gs_usb
table). A product of ``None`` names the whole vendor. ``role`` is what `sov rig init`
makes of it: ``camera-zed``, ``camera-oak``, ``can-gs_usb``, ``can-slcan``, ``gnss``,
``serial-bridge`` (a USB-serial chip: a tire MCU or a GNSS receiver behind it) or ``mcu``.
"""

from __future__ import annotations

from typing import NamedTuple


class UsbKind(NamedTuple):
    """What a VID:PID is."""

    name: str
    role: str
    hint: str = ""


KNOWN_USB: dict[tuple[int, int | None], UsbKind] = {
    (0x2B03, 0xF582): UsbKind("Stereolabs ZED 2 (UVC)", "camera-zed"),
    (0x2B03, 0xF880): UsbKind("Stereolabs ZED 2i (UVC)", "camera-zed"),
    (0x2B03, 0xF780): UsbKind("Stereolabs ZED Mini (UVC)", "camera-zed"),
    (0x2B03, 0xF682): UsbKind("Stereolabs ZED (UVC)", "camera-zed"),
    (0x2B03, None): UsbKind("Stereolabs ZED camera", "camera-zed"),
    (0x03E7, 0x2485): UsbKind("Luxonis OAK (Myriad X, not booted)", "camera-oak", "depthai boots it on open"),
    (0x03E7, 0xF63B): UsbKind("Luxonis OAK (Myriad X, booted)", "camera-oak"),
    (0x03E7, 0xF63C): UsbKind("Luxonis OAK (bootloader)", "camera-oak"),
    (0x03E7, None): UsbKind("Luxonis OAK / Intel Movidius", "camera-oak"),
    (0x1546, 0x01A7): UsbKind("u-blox 7 GNSS receiver", "gnss"),
    (0x1546, 0x01A8): UsbKind("u-blox 8 GNSS receiver", "gnss"),
    (0x1546, 0x01A9): UsbKind("u-blox 9 GNSS receiver (ZED-F9P/F9R)", "gnss"),
    (0x1546, None): UsbKind("u-blox GNSS receiver", "gnss"),
    (0x152A, 0x85C0): UsbKind("Septentrio GNSS receiver (mosaic, AsteRx)", "gnss"),
    (0x09D7, 0x0100): UsbKind("NovAtel GNSS receiver", "gnss"),
    (0x09D7, None): UsbKind("NovAtel GNSS receiver", "gnss"),
    (0x1D50, 0x606F): UsbKind("candleLight / CANable gs_usb CAN adapter", "can-gs_usb", "interface: gs_usb"),
    (0x1209, 0x2323): UsbKind("candleLight gs_usb CAN adapter (pid.codes)", "can-gs_usb", "interface: gs_usb"),
    (0x1CD2, 0x606F): UsbKind("CES CANext FD gs_usb CAN adapter", "can-gs_usb", "interface: gs_usb"),
    (0x16D0, 0x117E): UsbKind("CANable slcan CAN adapter", "can-slcan", "interface: slcan on its tty"),
    (0xAD50, 0x60C4): UsbKind("CANtact slcan CAN adapter", "can-slcan", "interface: slcan on its tty"),
    (0x0C72, 0x000C): UsbKind("PEAK PCAN-USB CAN adapter", "can-pcan", "interface: pcan"),
    (0x0403, 0x6001): UsbKind("FTDI FT232R USB-serial", "serial-bridge"),
    (0x0403, 0x6010): UsbKind("FTDI FT2232 USB-serial", "serial-bridge"),
    (0x0403, 0x6011): UsbKind("FTDI FT4232 USB-serial", "serial-bridge"),
    (0x0403, 0x6014): UsbKind("FTDI FT232H USB-serial", "serial-bridge"),
    (0x0403, 0x6015): UsbKind("FTDI FT-X USB-serial", "serial-bridge"),
    (0x0403, None): UsbKind("FTDI USB-serial", "serial-bridge"),
    (0x10C4, 0xEA60): UsbKind("Silicon Labs CP210x USB-serial", "serial-bridge"),
    (0x10C4, 0xEA70): UsbKind("Silicon Labs CP2105 dual USB-serial", "serial-bridge"),
    (0x1A86, 0x7523): UsbKind("WCH CH340 USB-serial", "serial-bridge"),
    (0x1A86, 0x55D4): UsbKind("WCH CH9102 USB-serial", "serial-bridge"),
    (0x0483, 0x5740): UsbKind("STM32 USB-CDC virtual COM port (MCU firmware)", "mcu"),
    (0x2E8A, 0x000A): UsbKind("Raspberry Pi RP2040 USB-CDC (MCU firmware)", "mcu"),
}


def identify(vid: int | None, pid: int | None) -> UsbKind | None:
    """What the device with this VID:PID is, or None when sov does not know it."""
    if vid is None:
        return None
    return KNOWN_USB.get((vid, pid)) or KNOWN_USB.get((vid, None))


def udev_hint(vid: int, pid: int) -> str:
    """A udev rule that gives the logged-in user access to the device."""
    return (
        f'no permission: add a udev rule, e.g. SUBSYSTEM=="usb", ATTR{{idVendor}}=="{vid:04x}", '
        f'ATTR{{idProduct}}=="{pid:04x}", MODE="0660", TAG+="uaccess" in /etc/udev/rules.d/70-sov.rules, '
        "then udevadm control --reload && udevadm trigger"
    )
