"""``sov simulate [SCENARIO.yaml] --out drive.mcap [--duration S]``: a simulated drive, fast."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sovkit.acquisition.session import manifest_path, resolve_parts
from sovkit.errors import ConfigError, LogExistsError
from sovkit.sim.scenario import load_scenario, packaged_scenario
from sovkit.timebase import now_ns
from sovkit.tools.cli import positive
from sovkit.tools.info import format_info, log_info


def run(args: argparse.Namespace) -> int:
    """Simulate the scenario and write the log."""
    from sovkit.sim.simulate import Simulation  # numpy/scipy/pillow only when the command runs

    out = Path(args.out)
    if out.exists():
        raise LogExistsError(f"{out} exists already, not overwriting.")
    path = Path(args.scenario) if args.scenario else None
    if path is None and args.packaged:
        path = packaged_scenario(args.packaged)
    scenario, text = load_scenario(path)
    if args.width or args.height:
        from dataclasses import replace

        try:
            cam = replace(
                scenario.camera, width=args.width or scenario.camera.width, height=args.height or scenario.camera.height
            )
        except ValueError as exc:
            raise ConfigError(f"--width/--height: {exc}") from exc
        scenario = replace(scenario, camera=cam)
    if args.single_thread:
        try:
            import cv2

            cv2.setNumThreads(1)
        except ImportError:
            pass
    sim = Simulation(
        scenario,
        out,
        scenario_text=text,
        scenario_path=str(path or packaged_scenario()),
        duration=args.duration,
        t0_ns=now_ns() // 1_000_000 * 1_000_000 if args.t0_ns == "now" else args.t0_ns,
        split_bytes=args.split_bytes,
        split_seconds=args.split_seconds,
    )
    interactive = sys.stderr.isatty() and not args.quiet

    def progress(done: float) -> None:
        if interactive:
            print(f"\rsimulating {out}: {done:.0f} / {sim.drive_s:.0f} s", end="", file=sys.stderr, flush=True)

    result = sim.run(progress)
    if interactive:
        print(file=sys.stderr)
    if not args.quiet:
        print(
            f"simulated {result.drive_seconds:.1f} s of {scenario.scenario!r} in {result.wall_seconds:.1f} s "
            f"({result.drive_seconds / max(result.wall_seconds, 1e-9):.2f} drive s per wall s): "
            f"{result.messages} messages, {result.frames} frames, {result.tire_samples} tire samples, "
            f"{result.epochs} GNSS epochs -> {out}"
        )
        if args.summary:
            print(format_info(log_info(sim_files(result.path, args))))
    return 0


def t0_arg(text: str) -> int | str:
    """``--t0-ns``: integer nanoseconds since the epoch, or ``now``."""
    if text == "now":
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected nanoseconds since the epoch or 'now'") from None


def sim_files(out: Path, args: argparse.Namespace) -> list[Path]:
    """The log, or the parts of the session when split."""
    if not (args.split_bytes or args.split_seconds):
        return [out]
    return resolve_parts(manifest_path(out))


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "simulate",
        help="write a simulated drive (tire, RTK GNSS, camera, ground truth) as fast as possible",
        description="Simulate SCENARIO.yaml (default: the packaged default scenario) and write one MCAP log "
        "with the topics and schemas of a real recording plus /sim/truth. The device bytes go through the "
        "same protocol decoders as `sov record`. --duration cuts the drive or repeats its speed profile.",
    )
    p.add_argument("scenario", nargs="?", help="scenario file (YAML); default: the packaged 'default'")
    p.add_argument("--packaged", metavar="NAME", help="a packaged scenario by name (default, night, stop-and-go)")
    p.add_argument("--out", "-o", required=True, help="output log (never overwritten)")
    p.add_argument(
        "--duration",
        "-d",
        type=positive("number of seconds"),
        help="seconds of drive (default: the speed profile once)",
    )
    p.add_argument("--width", type=int, help="camera width in pixels (overrides the scenario)")
    p.add_argument("--height", type=int, help="camera height in pixels (overrides the scenario)")
    p.add_argument(
        "--t0-ns",
        type=t0_arg,
        metavar="NS|now",
        help="host time of scenario t = 0 in ns since the epoch, or 'now' for the wall clock (default: the "
        "scenario's t0_ns, else 2026-12-11 14:40 UTC, so a scenario simulated again gives the same log)",
    )
    p.add_argument("--split-bytes", type=int, default=0, help="split into parts past this size (as output.split_bytes)")
    p.add_argument("--split-seconds", type=float, default=0.0, help="parts this long (as output.split_seconds)")
    p.add_argument("--single-thread", action="store_true", help="keep OpenCV on one thread (benchmarks)")
    p.add_argument("--summary", action="store_true", help="print `sov info` of the log at the end")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
