"""``sov fake gnss``: a fake RTK GNSS receiver (NMEA 0183) on a pseudo-terminal."""

from __future__ import annotations

import argparse
from pathlib import Path

from sovkit.errors import ConfigError
from sovkit.tools.signals import from_options, serve


def run_gnss(args: argparse.Namespace) -> int:
    """Stream until the source ends, --seconds or SIGINT/SIGTERM, then write the report."""
    # imported here: pynmeagps is the optional 'gnss' extra, and `sov --help` must work without it
    from sovkit.sim.fakes.gnss import FakeGnss, GnssFaults
    from sovkit.sim.world.nmea import SUPPORTED, load_trajectory

    if not 0.1 <= args.rate <= 50:
        raise ConfigError(f"--rate {args.rate:g}: expected 0.1..50 Hz (RTK receivers output 1..20 Hz)")
    if not args.speed > 0 or not args.max_gap > 0:
        raise ConfigError("--speed and --max-gap: expected positive numbers")
    sentences = tuple(s.strip().upper() for s in args.sentences.split(",") if s.strip())
    bad = [s for s in sentences if s not in SUPPORTED]
    if bad or not sentences:
        raise ConfigError(f"--sentences {args.sentences!r}: expected a comma list of {', '.join(SUPPORTED)}")
    if args.nmea_file and not Path(args.nmea_file).is_file():
        raise ConfigError(f"--nmea-file {args.nmea_file}: no such file")
    trajectory = load_trajectory(args.trajectory) if args.trajectory else None
    link = Path(args.link)
    link.parent.mkdir(parents=True, exist_ok=True)
    faults = from_options(GnssFaults, args)
    fake = FakeGnss(
        link,
        rate=args.rate,
        trajectory=trajectory,
        nmea_log=args.nmea_file,
        speed=args.speed,
        max_gap_s=args.max_gap,
        sentences=sentences,
        talker=args.talker,
        latency_ms=args.latency_ms,
        jitter_ms=args.jitter_ms,
        noise=args.noise,
        need_corrections=args.need_corrections,
        faults=faults,
        seed=args.seed,
    )

    source = args.nmea_file or args.trajectory or "built-in trajectory"
    return serve(fake, f"fake gnss on {link}: {source} at {args.rate:g} Hz", args)


def add_parser(devices: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``sov fake gnss``."""
    g = devices.add_parser(
        "gnss",
        help="fake RTK GNSS receiver (NMEA 0183) on a pseudo-terminal",
        description="Open a pseudo-terminal, symlink its slave to --link and, once a reader opens the port, "
        "stream NMEA at the receiver's timing: epochs on the UTC grid from a trajectory CSV (default: "
        "10 m/s straight line, RTK fixed), or a real NMEA log replayed at its own epoch timing. Whatever "
        "the host writes (init commands, RTCM corrections) is recorded in the report.",
    )
    g.add_argument("--link", required=True, help="path of the symlink to the pty slave (the rig's port)")
    g.add_argument("--rate", type=float, default=20.0, help="epochs/s for a trajectory (default 20)")
    src = g.add_mutually_exclusive_group()
    src.add_argument("--trajectory", metavar="FILE", help="trajectory CSV (see docs/protocols/gnss.md)")
    src.add_argument("--nmea-file", metavar="LOG", help="replay this NMEA log (gpsd '#' comment lines are skipped)")
    g.add_argument("--report", help="write JSON of everything sent (and received) to this file")
    g.add_argument("--seconds", type=float, help="stop after this long (default: end of the source)")
    g.add_argument("--speed", type=float, default=1.0, help="replay this many times faster (default 1)")
    g.add_argument("--max-gap", type=float, default=2.0, metavar="S", help="cap pauses in a replayed log (default 2 s)")
    g.add_argument("--sentences", default="GGA,RMC,VTG,GST,ZDA", help="sentences per epoch, in order")
    g.add_argument("--talker", default="GN", help="talker id (default GN; a trajectory's talker column wins)")
    g.add_argument("--latency-ms", type=float, default=20.0, help="output delay after the epoch (default 20)")
    g.add_argument("--jitter-ms", type=float, default=0.0, help="random extra output delay up to this")
    g.add_argument("--noise", type=float, default=1.0, help="scale of the RTK/GPS position noise (0: exact)")
    g.add_argument(
        "--need-corrections",
        action="store_true",
        help="report RTK fixed/float only while the host sends RTCM3 corrections (else GPS)",
    )
    g.add_argument("--bad-checksum-every", type=int, default=0, metavar="N", help="corrupt every Nth checksum")
    g.add_argument("--truncate-every", type=int, default=0, metavar="N", help="cut every Nth epoch's last sentence")
    g.add_argument("--garbage-every", type=int, default=0, metavar="N", help="binary garbage before every Nth epoch")
    g.add_argument("--unplug-at", type=float, help="seconds after start: pull the cable")
    g.add_argument("--unplug-for", type=float, default=1.0, help="seconds unplugged (default 1)")
    g.add_argument("--seed", type=int, default=0)
    g.set_defaults(func=run_gnss)
