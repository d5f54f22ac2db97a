"""``sov rig init --out RIG``: a starting rig file from the devices found."""

from __future__ import annotations

import argparse
from pathlib import Path

from sovkit.errors import LogExistsError


def run_init(args: argparse.Namespace) -> int:
    """Scan, write the rig (never over an existing file without --force)."""
    from sovkit.tools.devices import scan
    from sovkit.tools.rig_init import rig_text

    out = Path(args.out)
    if out.exists() and not args.force:
        raise LogExistsError(f"{out} exists already, not overwriting (--force to replace).")
    text, rig = rig_text(scan([Path(d) for d in args.scan]), args.name)
    out.write_text(text)
    print(f"{out}: rig {rig.rig!r} with {len(rig.devices)} devices ({', '.join(rig.devices)}); review the GUESS lines")
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser("rig", help="rig file tools (init)", description="Rig file tools.")
    rs = p.add_subparsers(dest="rig_command", metavar="ACTION", required=True)
    i = rs.add_parser(
        "init",
        help="write a starting rig from the devices `sov devices` finds",
        description="Scan like `sov devices` and write a rig file: GNSS receivers as nmea-serial, USB-serial "
        "bridges and MCU ports as tire-serial, gs_usb/slcan adapters and socketcan links as tire-can, ZED/OAK/UVC "
        "cameras, the ptys of running fakes by their link names. Guesses are marked GUESS in comments; the file is "
        "validated before it is written.",
    )
    i.add_argument("--out", "-o", required=True, help="rig file to write")
    i.add_argument("--name", default="my-rig", help="the rig's name (default my-rig)")
    i.add_argument("--scan", action="append", default=[], metavar="DIR", help="also look for pty links here")
    i.add_argument("--force", action="store_true", help="replace an existing file")
    i.set_defaults(func=run_init)
