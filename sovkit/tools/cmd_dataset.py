"""``sov dataset stats|plot DATASET``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sovkit.alignment.dataset import PairedDataset
from sovkit.alignment.report import format_stats, plot_pairs, stats


def run_stats(args: argparse.Namespace) -> int:
    """Table I and rejections."""
    s = stats(PairedDataset(args.dataset, args.split))
    print(json.dumps(s, indent=2) if args.json else format_stats(s))
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """A grid of pairs as PNG files."""
    paths = plot_pairs(PairedDataset(args.dataset, args.split), Path(args.out), args.count, args.seed)
    for p in paths:
        print(p)
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``sov dataset``."""
    p = sub.add_parser(
        "dataset", help="inspect a paired dataset", description="Statistics and plots of a paired dataset."
    )
    cmds = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    s = cmds.add_parser(
        "stats",
        help="pairs per road type x lighting (Table I), splits, rejections",
        description="Print the paper's Table I (pairs per road type x lighting), the splits and "
        "why keyframes were rejected.",
    )
    s.add_argument("dataset")
    s.add_argument("--split", help="only this split (train, val, test)")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(func=run_stats)
    pl = cmds.add_parser(
        "plot",
        help="PNG grids of pairs: image, tactile window over distance, spectrum",
        description="Draw random pairs: the camera image, the three tactile axes over distance and "
        "their spatial spectra, four pairs per PNG.",
    )
    pl.add_argument("dataset")
    pl.add_argument("--out", "-o", required=True, help="directory for the PNG files")
    pl.add_argument("--count", type=int, default=12, help="pairs to draw (default 12)")
    pl.add_argument("--split", help="only this split")
    pl.add_argument("--seed", type=int, default=0)
    pl.set_defaults(func=run_plot)
