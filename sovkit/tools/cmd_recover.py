"""``sov recover BROKEN.mcap|SESSION.session.json --out FIXED.mcap``."""

from __future__ import annotations

import argparse
from pathlib import Path

from sovkit.acquisition.recover import recover
from sovkit.acquisition.session import resolve_parts


def run(args: argparse.Namespace) -> int:
    """Rebuild a valid, indexed log; print what was recovered and what was lost."""
    report = recover(resolve_parts(args.log, missing_ok=True), Path(args.out), compression=args.compression)
    if not args.quiet:
        print(report.format())
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "recover",
        help="rebuild a valid, indexed log from a truncated one (crash, power loss, full disk)",
        description="Copy every whole record of LOG (a file, or a session manifest: its parts are joined) into OUT, "
        "which gets indexes and a summary; re-derive the decoded tire and GNSS messages that the drivers' stamping "
        "hold had not released from the raw topics, with the drivers' protocol code; report what came back and what "
        "was lost. The newest part of a session that is empty or missing (the drive ended right after a cut) is "
        "skipped and reported. OUT appears only when it is whole. LOG is never modified.",
    )
    p.add_argument("log", help="broken log, or <name>.session.json")
    p.add_argument("--out", "-o", required=True, help="the repaired log (never overwritten)")
    p.add_argument("--compression", choices=("zstd", "lz4", "none"), default="zstd")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
