"""``sov info FILE.mcap [--json]``."""

from __future__ import annotations

import argparse

from sovkit.tools.info import format_info, info_json, log_info


def run(args: argparse.Namespace) -> int:
    """Print the summary of each log; exit 1 if any is incomplete and --strict."""
    incomplete = False
    for path in args.logs:
        info = log_info(path)
        incomplete |= not info.complete
        print(info_json(info) if args.json else format_info(info))
    return 1 if (args.strict and incomplete) else 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "info",
        help="summarise logs: topics, rates, gaps, driver error counters",
        description="Per topic: schema, message count, first/last time, mean rate and gaps of the "
        "MCAP sequence; plus the counters drivers stored (CRC errors, lost samples, reconnects). "
        "Truncated logs are read up to the cut.",
    )
    p.add_argument("logs", nargs="+", metavar="FILE.mcap")
    p.add_argument("--json", action="store_true", help="machine-readable output")
    p.add_argument("--strict", action="store_true", help="exit 1 if a log is incomplete (no summary)")
    p.set_defaults(func=run)
