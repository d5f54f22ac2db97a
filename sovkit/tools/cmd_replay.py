"""``sov replay LOG [--speed X] [--link-dir DIR] [--can virtual:CH|udp_multicast:GROUP] --rig-out RIG``."""

from __future__ import annotations

import argparse
import threading
from pathlib import Path

from sovkit.tools.cli import positive
from sovkit.tools.signals import on_stop_signal


def run(args: argparse.Namespace) -> int:
    """Build the replay, write the rig, send until the log ends or SIGINT/SIGTERM."""
    from sovkit.tools.replay import Replay  # numpy, python-can: only when run

    rig_out = Path(args.rig_out)
    link_dir = Path(args.link_dir) if args.link_dir else rig_out.with_name(rig_out.stem + "-links")
    replay = Replay(args.log, link_dir, speed=args.speed, can=args.can, tail_s=args.tail)
    done = threading.Event()

    on_stop_signal(done.set)
    replay.start()
    replay.write_rig(rig_out)
    print(
        f"replaying {args.log} ({', '.join(replay.rig['devices'])}) x{args.speed:g} in {link_dir}; "
        f"{replay.duration_s():.1f} s once `sov record {rig_out}` opens the links",
        flush=True,
    )
    while not done.wait(0.2):
        if replay.wait(0):
            break
    replay.stop()
    if not args.quiet:
        for name, r in replay.report().items():
            print(f"  {name}: sent {r['sent']} of {r['events']}" + (f", {r['failed']} failed" if r["failed"] else ""))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "replay",
        help="replay a recorded drive's raw streams through fake devices (hardware in the loop)",
        description="Re-emit the raw streams of LOG (tire serial chunks or CAN frames, GNSS bytes, camera JPEGs) "
        "through pseudo-terminals, a fake slcan adapter or a python-can bus and the fake camera, at their "
        "original timing (or --speed times faster), and write RIG for `sov record`. Sending starts when the "
        "recorder has the ports open. Also replays CAN logs python-can reads (.asc, .blf, ...) and NMEA text logs.",
    )
    p.add_argument("log", help="MCAP log recorded by sovkit, a CAN log (.asc, .blf, ...) or an NMEA text log")
    p.add_argument("--rig-out", required=True, help="where to write the rig file for `sov record`")
    p.add_argument("--link-dir", help="directory for the port links and camera frames (default: beside the rig)")
    p.add_argument("--speed", type=positive("factor"), default=1.0, help="replay this many times faster (default 1)")
    p.add_argument(
        "--can",
        metavar="INTERFACE:CHANNEL",
        help="CAN frames onto a python-can bus (virtual:CH, udp_multicast:GROUP, socketcan:IFACE) instead of a "
        "fake slcan adapter on a pty",
    )
    p.add_argument("--tail", type=float, default=2.0, help="seconds to keep the links after the last byte")
    p.add_argument("--quiet", "-q", action="store_true", help="print only the start line")
    p.set_defaults(func=run)
