"""``sov devices [--json] [--scan DIR]``: serial ports, USB devices, cameras, CAN links, fake ptys."""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def run(args: argparse.Namespace) -> int:
    """Scan and print."""
    from sovkit.tools.devices import format_inventory, scan

    inv = scan([Path(d) for d in args.scan])
    print(json.dumps(inv.to_json(), indent=2) if args.json else format_inventory(inv))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "devices",
        help="list serial ports, USB devices, V4L2 cameras, CAN links and the ptys of running fakes",
        description="Serial ports (VID:PID, serial number, /dev/serial/by-id link), USB devices through pyusb with "
        "the ones sov knows named (ZED, OAK, u-blox, Septentrio, NovAtel, gs_usb and slcan CAN adapters, "
        "USB-serial bridges), V4L2 cameras with formats and sizes, socketcan links with state and bitrate, and "
        "symlinks to /dev/pts/* (the ports of `sov fake ...`) in /tmp/sov-sim, ./*-links and the --scan "
        "directories. A device you may not open is listed with a hint (udev rule, group).",
    )
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--scan", action="append", default=[], metavar="DIR", help="also look for pty links here")
    p.set_defaults(func=run)
