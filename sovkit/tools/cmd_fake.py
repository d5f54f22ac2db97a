"""``sov fake tire ...``: fake devices behind real OS boundaries.

``sov fake tire`` lives here; other fakes are modules listed in FAKE_DEVICES, each with
``add_parser(devices)`` registering one subcommand under ``sov fake``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import yaml

from sovkit.errors import ConfigError
from sovkit.sim.fakes.tire import FakeTire, TireFaults
from sovkit.tools.cli import iter_modules
from sovkit.tools.signals import from_options, serve

FAKE_DEVICES = [
    "sovkit.tools.cmd_fake_gnss",
    "sovkit.tools.cmd_fake_camera",
    "sovkit.tools.cmd_fake_rig",
]


def run_tire(args: argparse.Namespace) -> int:
    """Stream a fake tire until --seconds or SIGINT/SIGTERM, then write the report."""
    if not 1 <= args.rate <= 3200:
        raise ConfigError(f"--rate {args.rate}: expected 1..3200 Hz (the ADXL375's top rate is 3200)")
    if args.can or args.slcan_link:
        return run_can_tire(args)
    link = Path(args.link)
    link.parent.mkdir(parents=True, exist_ok=True)
    faults = from_options(TireFaults, args)
    fake = FakeTire(
        link, rate=args.rate, frame_samples=args.frame_samples, fmt=args.format, faults=faults, seed=args.seed
    )

    return serve(fake, f"fake tire on {link} -> {fake.pty.slave_name or 'pty'} at {args.rate} Hz", args)


def run_can_tire(args: argparse.Namespace) -> int:
    """``--can INTERFACE:CHANNEL`` or ``--slcan-link PATH``: the tire MCU on CAN (sovkit.sim.fakes.can)."""
    # imported here: python-can and cantools are the optional 'can' extra
    from sovkit.acquisition.config import load_rig
    from sovkit.drivers.tire.can_protocol import CanTireLayout, LayoutError
    from sovkit.sim.fakes.can import BusSink, CanFaults, CanSink, FakeCanTire, SlcanAdapter

    if args.corrupt_every or args.garbage_every:
        raise ConfigError("--corrupt-every/--garbage-every are serial faults; on CAN: --bad-dlc-every/--unknown-every")
    fd = args.fd
    try:
        if args.rig:
            rig, _ = load_rig(args.rig)
            cfg = rig.devices.get(args.device or "")
            if cfg is None or cfg.kind != "tire-can":
                names = [n for n, c in rig.devices.items() if c.kind == "tire-can"]
                raise ConfigError(f"--device {args.device!r}: not a tire-can device of {args.rig}; it has {names}")
            layout, fd = cfg.layout(), cfg.fd
        else:
            layout = CanTireLayout.load(None, None, fd=fd)
    except LayoutError as exc:
        raise ConfigError(str(exc)) from exc
    sink: CanSink
    if args.slcan_link:
        link = Path(args.slcan_link)
        link.parent.mkdir(parents=True, exist_ok=True)
        sink, where = SlcanAdapter(link), f"slcan adapter on {link}"
    else:
        interface, _, channel = args.can.partition(":")
        if interface == "virtual":
            raise ConfigError(
                "--can virtual:...: python-can's virtual bus lives inside one process; "
                "use udp_multicast:GROUP or socketcan:vcan0"
            )
        if not channel:
            raise ConfigError(f"--can {args.can!r}: expected INTERFACE:CHANNEL, e.g. udp_multicast:ff01::5ac:1")
        if args.unplug_at is not None:
            raise ConfigError("--unplug-at needs --slcan-link (a bus has no cable to pull)")
        sink, where = BusSink(interface, channel, fd=fd, **_options(args.can_option)), args.can
    tick_ns = layout.time_tick_ns
    faults = from_options(CanFaults, args, counter_start=args.counter_start_us * 1000 // tick_ns)
    try:
        fake = FakeCanTire(
            sink, layout, rate=args.rate, frame_samples=args.frame_samples, faults=faults, seed=args.seed
        )
    except ValueError as exc:
        raise ConfigError(str(exc)) from exc

    banner = f"fake tire ({layout.message.name} 0x{layout.frame_id:X}) on {where} at {args.rate} Hz"
    return serve(fake, banner, args, refused_on=where)


def _options(items: list[str]) -> dict[str, int | float | str | bool]:
    """``KEY=VALUE`` python-can bus arguments; values are parsed as YAML scalars (0, 0.5, true)."""
    out: dict[str, int | float | str | bool] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"--can-option {item!r}: expected KEY=VALUE, e.g. port=43114")
        out[key] = yaml.safe_load(value)
    return out


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``sov fake`` and its devices."""
    p = sub.add_parser(
        "fake",
        help="run a fake device behind a real pty/bus",
        description="Fake devices for hardware-in-the-loop tests.",
    )
    devices = p.add_subparsers(dest="device", metavar="DEVICE", required=True)
    t = devices.add_parser(
        "tire",
        help="fake ADXL375 tire MCU on a pseudo-terminal or a CAN bus",
        description="Open a pseudo-terminal, symlink its slave to --link and stream tire frames at "
        "the device's timing once a reader opens the port. With --can or --slcan-link the MCU "
        "speaks CAN (docs/protocols/tire-can.md). Faults are optional.",
    )
    where = t.add_mutually_exclusive_group(required=True)
    where.add_argument("--link", help="path of the symlink to the pty slave (the rig's port)")
    where.add_argument(
        "--can",
        metavar="INTERFACE:CHANNEL",
        help="send CAN frames on a python-can bus that crosses "
        "processes, e.g. udp_multicast:ff01::5ac:1 (loopback only) or socketcan:vcan0",
    )
    where.add_argument(
        "--slcan-link",
        metavar="PATH",
        help="be an slcan (Lawicel) USB-CAN adapter on a pty symlinked at PATH (read it with interface: slcan)",
    )
    t.add_argument("--rate", type=float, default=500.0, help="samples/s (default 500, up to 3200)")
    t.add_argument("--seconds", type=float, help="stop after this long (default: until interrupted)")
    t.add_argument("--report", help="write JSON of everything sent to this file")
    t.add_argument("--format", choices=["frame-v1", "ascii"], default="frame-v1")
    t.add_argument("--frame-samples", type=int, help="samples per frame (default rate/100)")
    t.add_argument("--drop-every", type=int, default=0, metavar="N", help="drop every Nth frame")
    t.add_argument("--corrupt-every", type=int, default=0, metavar="N", help="corrupt every Nth frame")
    t.add_argument("--garbage-every", type=int, default=0, metavar="N", help="garbage before every Nth frame")
    t.add_argument("--jitter-ms", type=float, default=0.0, help="random extra latency up to this")
    t.add_argument("--drift-ppm", type=float, default=0.0, help="device clock error in ppm")
    t.add_argument("--counter-start-us", type=int, default=0, help="initial device counter (test the u32 wrap)")
    t.add_argument("--reset-at", type=float, help="seconds after start: device resets")
    t.add_argument("--reset-count", type=int, default=1, metavar="N", help="reboots from --reset-at on (default 1)")
    t.add_argument("--reset-every", type=float, default=0.2, help="seconds between those reboots (default 0.2)")
    t.add_argument(
        "--corrupt-time-every", type=int, default=0, metavar="N", help="ascii: counter of every Nth frame far ahead"
    )
    t.add_argument("--stall-at", type=float, help="CAN: seconds after start: frames held back, then a burst")
    t.add_argument("--stall-for", type=float, default=1.0, help="CAN: seconds held back (default 1)")
    t.add_argument("--unplug-at", type=float, help="seconds after start: pull the cable")
    t.add_argument("--unplug-for", type=float, default=1.0, help="seconds unplugged (default 1)")
    t.add_argument("--seed", type=int, default=0)
    c = t.add_argument_group("CAN (with --can or --slcan-link)")
    c.add_argument("--fd", action="store_true", help="CAN FD layout (0x376, up to 9 samples per frame)")
    c.add_argument("--rig", help="take the DBC and signal map from this rig's tire-can --device")
    c.add_argument("--device", help="the tire-can device of --rig")
    c.add_argument(
        "--can-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="python-can bus argument, e.g. port=43114 (repeatable)",
    )
    c.add_argument("--unknown-every", type=int, default=0, metavar="N", help="a foreign frame before every Nth")
    c.add_argument("--bad-dlc-every", type=int, default=0, metavar="N", help="every Nth frame two bytes short")
    c.add_argument("--error-every", type=int, default=0, metavar="N", help="an error frame before every Nth (bus)")
    c.add_argument("--bus-off-at", type=float, help="seconds after start: a bus-off error frame (bus)")
    t.set_defaults(func=run_tire)
    for module in iter_modules(FAKE_DEVICES):
        module.add_parser(devices)  # type: ignore[attr-defined]
