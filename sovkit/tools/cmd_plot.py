"""``sov plot LOG --out DIR``: PNGs of a log for a person to read at a glance."""

from __future__ import annotations

import argparse


def run(args: argparse.Namespace) -> int:
    """Write the PNGs and list them."""
    from sovkit.tools.plot import plot_log  # matplotlib: only when run

    paths = plot_log(args.log, args.out)
    if not args.quiet:
        for p in paths:
            print(p)
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "plot",
        help="PNGs of a log: tactile signal and spectrogram, speed, fix quality, track, frame intervals, clock",
        description="Per tire: acceleration per axis over time and its spectrogram; GNSS speed and fix quality over "
        "time; the ENU track coloured by fix quality and by road label; per camera: frame intervals and drops; per "
        "device: receive time minus stamp (the clock offset) over time. Existing PNGs of the same name are replaced.",
    )
    p.add_argument("log", help="MCAP log (a truncated one is plotted up to the cut)")
    p.add_argument("--out", "-o", required=True, help="output directory (created)")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
