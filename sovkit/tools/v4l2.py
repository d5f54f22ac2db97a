"""V4L2 cameras: the nodes in ``/sys/class/video4linux`` and, through the kernel's ioctls,
their capture formats and frame sizes (``VIDIOC_QUERYCAP``, ``VIDIOC_ENUM_FMT``,
``VIDIOC_ENUM_FRAMESIZES``; the structs of ``linux/videodev2.h``)."""

from __future__ import annotations

import errno
import fcntl
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

VIDIOC_QUERYCAP = 0x80685600  # _IOR('V', 0, struct v4l2_capability[104])
VIDIOC_ENUM_FMT = 0xC0405602  # _IOWR('V', 2, struct v4l2_fmtdesc[64])
VIDIOC_ENUM_FRAMESIZES = 0xC02C564A  # _IOWR('V', 74, struct v4l2_frmsizeenum[44])
BUF_TYPE_VIDEO_CAPTURE = 1
CAP_VIDEO_CAPTURE = 0x1
CAP_DEVICE_CAPS = 0x80000000
FRMSIZE_DISCRETE = 1


@dataclass
class VideoFormat:
    """One pixel format of a capture node and its frame sizes (``WxH``, or a ``min-max`` range)."""

    fourcc: str
    description: str
    sizes: list[str] = field(default_factory=list)


@dataclass
class VideoDevice:
    """One V4L2 node."""

    device: str
    name: str
    capture: bool | None = None  # None: not known (no access)
    bus_info: str = ""
    usb_id: str = ""  # VID:PID of the USB device behind it, from sysfs
    formats: list[VideoFormat] = field(default_factory=list)
    access: str = "ok"


def _fourcc(code: int) -> str:
    return struct.pack("<I", code).decode("ascii", "replace").strip()


def _cstr(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def _formats(fd: int) -> list[VideoFormat]:
    out = []
    for index in range(64):
        buf = bytearray(struct.pack("<III32sII3I", index, BUF_TYPE_VIDEO_CAPTURE, 0, b"", 0, 0, 0, 0, 0))
        try:
            fcntl.ioctl(fd, VIDIOC_ENUM_FMT, buf)
        except OSError:
            break  # EINVAL: no more formats
        _, _, _, desc, pixfmt, *_ = struct.unpack("<III32sII3I", buf)
        fmt = VideoFormat(_fourcc(pixfmt), _cstr(desc))
        for j in range(256):
            fs = bytearray(struct.pack("<III6I2I", j, pixfmt, 0, *([0] * 8)))
            try:
                fcntl.ioctl(fd, VIDIOC_ENUM_FRAMESIZES, fs)
            except OSError:
                break
            _, _, kind, *dims = struct.unpack("<III6I2I", fs)
            if kind == FRMSIZE_DISCRETE:
                fmt.sizes.append(f"{dims[0]}x{dims[1]}")
            else:  # continuous / stepwise: min_w, max_w, step_w, min_h, max_h, step_h
                fmt.sizes.append(f"{dims[0]}x{dims[3]}-{dims[1]}x{dims[4]}")
                break
        out.append(fmt)
    return out


def probe(dev: VideoDevice) -> None:
    """Fill in capabilities and formats from the device (or say why not)."""
    try:
        fd = os.open(dev.device, os.O_RDWR | os.O_NONBLOCK)
    except OSError as exc:
        if exc.errno in (errno.EACCES, errno.EPERM):
            dev.access = "no permission: add yourself to the video group (sudo usermod -aG video $USER)"
        else:
            dev.access = f"cannot open ({exc.strerror})"
        return
    try:
        cap = bytearray(104)
        fcntl.ioctl(fd, VIDIOC_QUERYCAP, cap)
        _, card, bus, _, caps, device_caps = struct.unpack_from("<16s32s32sIII", cap)
        effective = device_caps if caps & CAP_DEVICE_CAPS else caps
        dev.capture = bool(effective & CAP_VIDEO_CAPTURE)  # UVC cameras also expose a metadata node
        dev.name = dev.name or _cstr(card)
        dev.bus_info = _cstr(bus)
        if dev.capture:
            dev.formats = _formats(fd)
    except OSError as exc:
        dev.access = f"not a V4L2 device ({exc.strerror})"
    finally:
        os.close(fd)


def _usb_id(node: Path) -> str:
    """VID:PID from the USB device directory above the node's ``device`` link."""
    device = node / "device"
    for parent in [device.resolve(), *device.resolve().parents][:4]:
        vid, pid = parent / "idVendor", parent / "idProduct"
        if vid.is_file() and pid.is_file():
            return f"{vid.read_text().strip()}:{pid.read_text().strip()}"
    return ""


def list_video(
    sysfs: Path = Path("/sys/class/video4linux"), dev_dir: Path = Path("/dev")
) -> tuple[list[VideoDevice], list[str]]:
    """V4L2 nodes with their formats; capture-less nodes (metadata) are left out once probed."""
    if not sysfs.is_dir():
        return [], []
    out = []
    for node in sorted(sysfs.iterdir(), key=lambda p: (len(p.name), p.name)):
        name = (node / "name").read_text().strip() if (node / "name").is_file() else ""
        dev = VideoDevice(str(dev_dir / node.name), name, usb_id=_usb_id(node))
        if Path(dev.device).exists():
            probe(dev)
        else:
            dev.access = "no device node"
        if dev.capture is not False:
            out.append(dev)
    return out, []
