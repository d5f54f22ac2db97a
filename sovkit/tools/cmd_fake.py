"""``sov fake tire ...``: fake devices behind real OS boundaries.

``sov fake tire`` lives here; other fakes are modules listed in FAKE_DEVICES, each with
``add_parser(devices)`` registering one subcommand under ``sov fake``.
"""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from types import FrameType

from sovkit.errors import ConfigError
from sovkit.sim.fake_tire import FakeTire, TireFaults
from sovkit.tools.cli import iter_modules

FAKE_DEVICES = [
    "sovkit.tools.fake_gnss_cmd",
    "sovkit.tools.fake_camera_cmd",
    "sovkit.tools.fake_rig_cmd",
]


def run_tire(args: argparse.Namespace) -> int:
    """Stream a fake tire until --seconds or SIGINT/SIGTERM, then write the report."""
    if not 1 <= args.rate <= 3200:
        raise ConfigError(f"--rate {args.rate}: expected 1..3200 Hz (the ADXL375's top rate is 3200)")
    link = Path(args.link)
    link.parent.mkdir(parents=True, exist_ok=True)
    faults = TireFaults(
        drop_every=args.drop_every,
        corrupt_every=args.corrupt_every,
        garbage_every=args.garbage_every,
        jitter_ms=args.jitter_ms,
        drift_ppm=args.drift_ppm,
        counter_start_us=args.counter_start_us,
        reset_at=args.reset_at,
        unplug_at=args.unplug_at,
        unplug_for=args.unplug_for,
    )
    fake = FakeTire(
        link, rate=args.rate, frame_samples=args.frame_samples, fmt=args.format, faults=faults, seed=args.seed
    )

    def on_signal(_sig: int, _frame: FrameType | None) -> None:
        fake.stop()

    signal.signal(signal.SIGINT, on_signal)
    signal.signal(signal.SIGTERM, on_signal)
    print(f"fake tire on {link} -> {fake.pty.slave_name or 'pty'} at {args.rate} Hz", flush=True)
    report = fake.run(args.seconds)
    if args.report:
        report.save(args.report)
    return 0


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
        help="fake ADXL375 tire MCU on a pseudo-terminal",
        description="Open a pseudo-terminal, symlink its slave to --link and stream tire frames at "
        "the device's timing once a reader opens the port. Faults are optional.",
    )
    t.add_argument("--link", required=True, help="path of the symlink to the pty slave (the rig's port)")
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
    t.add_argument("--unplug-at", type=float, help="seconds after start: pull the cable")
    t.add_argument("--unplug-for", type=float, default=1.0, help="seconds unplugged (default 1)")
    t.add_argument("--seed", type=int, default=0)
    t.set_defaults(func=run_tire)
    for module in iter_modules(FAKE_DEVICES):
        module.add_parser(devices)  # type: ignore[attr-defined]
