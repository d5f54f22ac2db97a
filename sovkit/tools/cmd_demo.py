"""``sov demo``: the whole job on the built-in simulated rig, no hardware."""

from __future__ import annotations

import argparse
import tempfile
import threading
from pathlib import Path

import yaml

from sovkit.acquisition.config import packaged_rig, parse_rig
from sovkit.acquisition.recorder import Recorder
from sovkit.errors import LogExistsError
from sovkit.sim.fake_tire import FakeTire, TireFaults
from sovkit.tools.info import format_info, log_info


def run(args: argparse.Namespace) -> int:
    """Start the fake tire on a pty, record it for --seconds, print the log summary."""
    out = Path(args.out)
    if out.exists():
        raise LogExistsError(f"{out} exists already, not overwriting.")
    with tempfile.TemporaryDirectory(prefix="sov-demo-") as tmp:
        link = Path(tmp) / "tire_fr"
        data = yaml.safe_load(packaged_rig("sim-tire").read_text())
        data["devices"]["tire_fr"]["port"] = str(link)
        data["devices"]["tire_fr"]["rate"] = args.rate
        rig = parse_rig(data)
        fake = FakeTire(link, rate=args.rate, faults=TireFaults(jitter_ms=2.0, drift_ppm=50.0))
        thread = threading.Thread(target=fake.run, daemon=True)
        thread.start()
        while not link.exists():
            threading.Event().wait(0.01)
        print(f"recording the simulated rig for {args.seconds:.0f} s -> {out}", flush=True)
        Recorder(rig, out, rig_text=yaml.safe_dump(data)).run(args.seconds)
        fake.stop()
        thread.join()
    print(format_info(log_info(out)))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "demo",
        help="record the built-in simulated rig and summarise the log",
        description="Runs the fake tire MCU on a pseudo-terminal, records it with the real driver "
        "and writer, and prints `sov info` of the result.",
    )
    p.add_argument("--out", "-o", default="demo.mcap", help="output log (default demo.mcap)")
    p.add_argument("--seconds", type=float, default=5.0, help="how long to record (default 5)")
    p.add_argument("--rate", type=float, default=500.0, help="tire sample rate (default 500)")
    p.set_defaults(func=run)
