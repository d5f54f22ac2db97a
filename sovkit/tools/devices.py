"""``sov devices``: what is plugged in (or faked) that a rig can use.

Serial ports (pyserial ``list_ports``, with their ``/dev/serial/by-id`` links), USB devices
(pyusb, named from :mod:`sovkit.tools.usb_ids`), V4L2 cameras (:mod:`sovkit.tools.v4l2`),
socketcan links (``ip -details -json link``) and the pty links of running fakes (symlinks to
``/dev/pts/*`` in the scanned directories). A device the user may not open is listed with
the reason and a hint, never an exception.
"""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from sovkit.tools.usb_ids import identify, udev_hint
from sovkit.tools.v4l2 import VideoDevice, list_video

DEFAULT_LINK_DIRS = (Path("/tmp/sov-sim"),)  # noqa: S108 (only listed, never written); the packaged sim-tire rig's (`sov fake tire --link /tmp/sov-sim/...`)
DIALOUT_HINT = "no permission: add yourself to the port's group (usually dialout: sudo usermod -aG dialout $USER)"


@dataclass
class SerialPort:
    """One serial port."""

    device: str
    by_id: str = ""
    vid: int | None = None
    pid: int | None = None
    serial_number: str = ""
    description: str = ""
    known: str = ""  # what sov knows the VID:PID as
    role: str = ""
    access: str = "ok"  # ok | a reason with a hint


@dataclass
class UsbDevice:
    """One USB device."""

    vid: int
    pid: int
    bus: int | None = None
    address: int | None = None
    manufacturer: str = ""
    product: str = ""
    serial_number: str = ""
    known: str = ""
    role: str = ""
    hint: str = ""
    access: str = "ok"


@dataclass
class CanLink:
    """One socketcan network interface."""

    name: str
    kind: str  # can | vcan | ...
    state: str = ""  # operstate, and the controller state (ERROR-ACTIVE, BUS-OFF...) for real CAN
    bitrate: int | None = None


@dataclass
class PtyLink:
    """A symlink to a pty slave: the port of a running fake (or `sov replay`)."""

    link: str
    target: str
    alive: bool  # the pty exists (the fake still runs)


@dataclass
class Inventory:
    """Everything :func:`scan` found, and what it could not look at."""

    serial: list[SerialPort] = field(default_factory=list)
    usb: list[UsbDevice] = field(default_factory=list)
    video: list[VideoDevice] = field(default_factory=list)
    can: list[CanLink] = field(default_factory=list)
    ptys: list[PtyLink] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        """Plain data for ``--json``."""
        return asdict(self)


def _by_id(dev_dir: Path) -> dict[str, str]:
    """Resolved device path -> its ``/dev/serial/by-id`` link."""
    out: dict[str, str] = {}
    by_id = dev_dir / "serial" / "by-id"
    if by_id.is_dir():
        for link in sorted(by_id.iterdir()):
            out[str(link.resolve())] = str(link)
    return out


def _access(path: str, hint: str) -> str:
    if os.access(path, os.R_OK | os.W_OK):
        return "ok"
    return hint if os.path.exists(path) else "missing"


def list_serial(dev_dir: Path = Path("/dev")) -> list[SerialPort]:
    """The serial ports pyserial sees, with their by-id links and what sov knows them as."""
    from serial.tools import list_ports

    by_id = _by_id(dev_dir)
    ports = []
    for p in sorted(list_ports.comports(), key=lambda p: p.device):
        kind = identify(p.vid, p.pid)
        ports.append(
            SerialPort(
                device=p.device,
                by_id=by_id.get(str(Path(p.device).resolve()), ""),
                vid=p.vid,
                pid=p.pid,
                serial_number=p.serial_number or "",
                description=p.description if p.description != "n/a" else "",
                known=kind.name if kind else "",
                role=kind.role if kind else "",
                access=_access(p.device, DIALOUT_HINT),
            )
        )
    return ports


def _usb_string(dev: Any, attr: str) -> tuple[str, int | None]:
    """A string descriptor, or ('', errno) when the device cannot be read."""
    try:
        return str(getattr(dev, attr) or ""), None
    except ValueError:  # pyusb: no langid, i.e. the device could not be opened
        return "", errno.EACCES
    except Exception as exc:  # usb.core.USBError, NotImplementedError of a partial backend
        return "", getattr(exc, "errno", None) or errno.EIO


def list_usb(backend: Any = None) -> tuple[list[UsbDevice], list[str]]:
    """USB devices through pyusb (``backend``: any ``usb.backend.IBackend``; default libusb).

    Returns the devices and notes (no pyusb, no libusb backend) instead of raising.
    """
    try:
        import usb.core
    except ImportError:
        return [], ["USB: pyusb is not installed (pip install pyusb); serial ports are still listed"]
    try:
        found = list(usb.core.find(find_all=True, backend=backend))
    except usb.core.NoBackendError:
        return [], ["USB: pyusb has no libusb backend (install libusb-1.0-0); serial ports are still listed"]
    devices = []
    for dev in found:
        kind = identify(dev.idVendor, dev.idProduct)
        strings: dict[str, str] = {}
        failed: int | None = None
        for attr in ("manufacturer", "product", "serial_number"):
            text, err = _usb_string(dev, attr) if getattr(dev, f"i{_desc(attr)}", 0) else ("", None)
            strings[attr] = text
            failed = failed or err
        access = "ok"
        if failed in (errno.EACCES, errno.EPERM):
            access = udev_hint(dev.idVendor, dev.idProduct)
        elif failed is not None:
            access = f"cannot read its strings ({os.strerror(failed)})"
        devices.append(
            UsbDevice(
                vid=dev.idVendor,
                pid=dev.idProduct,
                bus=dev.bus,
                address=dev.address,
                known=kind.name if kind else "",
                role=kind.role if kind else "",
                hint=kind.hint if kind else "",
                access=access,
                **strings,
            )
        )
    return sorted(devices, key=lambda d: (d.bus or 0, d.address or 0)), []


def _desc(attr: str) -> str:
    return {"manufacturer": "Manufacturer", "product": "Product", "serial_number": "SerialNumber"}[attr]


def list_can(sys_net: Path = Path("/sys/class/net")) -> list[CanLink]:
    """socketcan links: from ``ip -details -json link`` (state, bitrate), else from sysfs."""
    ip = shutil.which("ip")
    if ip:
        proc = subprocess.run([ip, "-details", "-json", "link"], capture_output=True, text=True, check=False)
        if proc.returncode == 0 and proc.stdout.strip():
            links = []
            for link in json.loads(proc.stdout):
                info = link.get("linkinfo", {})
                kind = info.get("info_kind", "")
                if link.get("link_type") != "can" and kind not in ("can", "vcan", "vxcan"):
                    continue
                data = info.get("info_data", {})
                state = "/".join(s for s in (link.get("operstate", ""), data.get("state", "")) if s)
                bitrate = data.get("bittiming", {}).get("bitrate")
                links.append(CanLink(link["ifname"], kind or "can", state, int(bitrate) if bitrate else None))
            return links
    links = []
    if sys_net.is_dir():
        for net in sorted(sys_net.iterdir()):
            if (net / "type").is_file() and (net / "type").read_text().strip() == "280":  # ARPHRD_CAN
                state = (net / "operstate").read_text().strip() if (net / "operstate").is_file() else ""
                links.append(CanLink(net.name, "can", state))
    return links


def list_ptys(dirs: list[Path]) -> list[PtyLink]:
    """Symlinks to ``/dev/pts/*`` directly in ``dirs`` (a fake's ``--link``, `sov fake rig`'s link dir)."""
    out = []
    seen: set[str] = set()
    for d in dirs:
        if not d.is_dir():
            continue
        for entry in sorted(d.iterdir()):
            if not entry.is_symlink() or entry.name.endswith(".tmp"):
                continue
            target = os.readlink(entry)
            if target.startswith("/dev/pts/") and str(entry.absolute()) not in seen:
                seen.add(str(entry.absolute()))
                out.append(PtyLink(str(entry.absolute()), target, os.path.exists(target)))
    return out


def default_scan_dirs(cwd: Path | None = None) -> list[Path]:
    """The packaged rig's fake link dir, and the ``*-links`` dirs `sov fake rig`/`sov replay` make beside a rig."""
    cwd = cwd or Path.cwd()
    return [*DEFAULT_LINK_DIRS, *sorted(p for p in cwd.glob("*-links") if p.is_dir())]


def scan(scan_dirs: list[Path] | None = None, *, usb_backend: Any = None, root: Path = Path("/")) -> Inventory:
    """Look at everything; ``scan_dirs`` are searched for pty links besides the defaults."""
    inv = Inventory()
    inv.serial = list_serial(root / "dev")
    inv.usb, notes = list_usb(usb_backend)
    inv.notes += notes
    inv.video, notes = list_video(root / "sys" / "class" / "video4linux", root / "dev")
    inv.notes += notes
    inv.can = list_can(root / "sys" / "class" / "net")
    inv.ptys = list_ptys([*(scan_dirs or []), *default_scan_dirs()])
    for port in inv.serial:
        if port.access not in ("ok", "missing"):
            inv.notes.append(f"{port.device}: {port.access}")
    return inv


def format_inventory(inv: Inventory) -> str:
    """A readable listing."""
    lines = ["serial ports:"]
    for p in inv.serial:
        ids = f"{p.vid:04x}:{p.pid:04x}" if p.vid is not None and p.pid is not None else "-"
        what = p.known or p.description
        lines.append(f"  {p.device:<16} {ids:<10} {what}" + (f"  sn {p.serial_number}" if p.serial_number else ""))
        if p.by_id:
            lines.append(f"    {p.by_id}")
        if p.access != "ok":
            lines.append(f"    {p.access}")
    lines += ["  (none)"] if not inv.serial else []
    lines.append("USB devices:")
    for u in inv.usb:
        what = u.known or " ".join(s for s in (u.manufacturer, u.product) if s) or "(unknown)"
        extra = f"  sn {u.serial_number}" if u.serial_number else ""
        lines.append(f"  {u.bus or 0:03d}:{u.address or 0:03d} {u.vid:04x}:{u.pid:04x} {what}{extra}")
        if u.hint:
            lines.append(f"    rig: {u.hint}")
        if u.access != "ok":
            lines.append(f"    {u.access}")
    lines += ["  (none)"] if not inv.usb else []
    lines.append("V4L2 cameras:")
    for v in inv.video:
        lines.append(f"  {v.device:<16} {v.name}" + (f"  ({v.access})" if v.access != "ok" else ""))
        for fmt in v.formats:
            sizes = ", ".join(fmt.sizes[:8]) + (" ..." if len(fmt.sizes) > 8 else "")
            lines.append(f"    {fmt.fourcc} {fmt.description}: {sizes}")
    lines += ["  (none)"] if not inv.video else []
    lines.append("CAN links (socketcan):")
    for c in inv.can:
        rate = f" {c.bitrate} bit/s" if c.bitrate else ""
        lines.append(f"  {c.name:<10} {c.kind:<5} {c.state}{rate}")
    lines += ["  (none)"] if not inv.can else []
    lines.append("pty links (fakes):")
    lines += [f"  {p.link} -> {p.target}" + ("" if p.alive else " (gone)") for p in inv.ptys] or ["  (none)"]
    lines += [f"note: {n}" for n in inv.notes]
    return "\n".join(lines)
