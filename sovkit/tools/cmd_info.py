"""``sov info LOG... [--json] [--strict]``: a health report per log."""

from __future__ import annotations

import argparse
import json
from dataclasses import asdict

from sovkit.tools.health import OK
from sovkit.tools.info import format_info, log_info


def run(args: argparse.Namespace) -> int:
    """Print the report of each log; with --strict exit 1 unless every log is ok."""
    infos = [log_info(path) for path in args.logs]
    if args.json:
        body = [asdict(i) for i in infos]
        print(json.dumps(body[0] if len(body) == 1 else body, indent=2))
    else:
        print("\n\n".join(format_info(i) for i in infos))
    return 1 if (args.strict and any(i.verdict != OK for i in infos)) else 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "info",
        help="health report of logs: rates, gaps, drops, CRC errors, GNSS fix, clock, verdicts",
        description="Per topic: messages, rate and gaps from the measured times (header stamps), sequence "
        "jumps and receive latency. Per device: a verdict (ok / degraded / missing) with its reasons, the "
        "driver's counters (CRC errors, lost samples, reconnects), the clock model (drift, latency, GNSS stamp "
        "offset) and the GNSS fix-quality share and outages; plus the labels. Truncated logs are read up to "
        "the cut (counters from the last /diagnostics).",
    )
    p.add_argument("logs", nargs="+", metavar="LOG", help="MCAP log(s); each is reported on its own")
    p.add_argument("--json", action="store_true", help="machine-readable output (a list for several logs)")
    p.add_argument("--strict", action="store_true", help="exit 1 unless every stream of every log is ok")
    p.set_defaults(func=run)
