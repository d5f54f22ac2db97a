"""``sov export LOG --topic T [--format csv|parquet] [--out FILE]``."""

from __future__ import annotations

import argparse
from pathlib import Path

from sovkit.errors import LogExistsError


def run(args: argparse.Namespace) -> int:
    """Decode the topic and write the table."""
    from sovkit.tools.export import topic_table, write_table  # pyarrow: only when run

    fmt = args.format or (Path(args.out).suffix.lstrip(".") if args.out else "csv")
    out = Path(args.out) if args.out else Path(args.log).with_suffix("").with_name(
        Path(args.log).stem + args.topic.replace("/", "_") + f".{fmt}"
    )
    if out.exists() and not args.force:
        raise LogExistsError(f"{out} exists already, not overwriting (--force to replace).")
    rows = write_table(topic_table(args.log, args.topic), out, fmt)
    if not args.quiet:
        print(f"{rows} messages of {args.topic} -> {out}")
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "export",
        help="one topic's decoded messages as a flat CSV or Parquet table",
        description="One row per message (log_time, publish_time, sequence, then one column per field, nested "
        "fields dotted, arrays indexed), for pandas, MATLAB or a spreadsheet. Fixed-layout topics (Imu, "
        "NavSatFix, ...) are decoded in bulk; byte payloads (images, raw chunks) become <field>.size.",
    )
    p.add_argument("log", help="MCAP log")
    p.add_argument("--topic", "-t", required=True, help="topic to export, e.g. /tire/fr/accel")
    p.add_argument("--format", "-f", choices=["csv", "parquet"], help="default: from --out's suffix, else csv")
    p.add_argument("--out", "-o", help="output file (default: <log><topic>.<format> beside the log)")
    p.add_argument("--force", action="store_true", help="replace an existing output file")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
