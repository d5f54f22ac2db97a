"""``sov record RIG.yaml --out FILE.mcap [--duration S]``."""

from __future__ import annotations

import argparse
import sys
from datetime import UTC, datetime
from pathlib import Path

from sovkit.acquisition.config import load_rig
from sovkit.acquisition.recorder import Recorder
from sovkit.tools.info import format_info, log_info


def default_name(rig: str) -> str:
    """``<rig>-YYYYmmddTHHMMSSZ.mcap``: one timestamped log per drive."""
    return f"{rig}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}.mcap"


def run(args: argparse.Namespace) -> int:
    """Record until the duration passes or Ctrl-C / SIGTERM."""
    rig, text = load_rig(args.rig)
    out = Path(args.out) if args.out else Path(rig.output.directory) / default_name(rig.rig)
    live = None
    if args.live:
        from sovkit.acquisition.live import FoxgloveLive

        live = FoxgloveLive(host=args.live_host, port=args.live_port)
        live.start()
        print(f"live view: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
    recorder = Recorder(rig, out, rig_text=text, listener=live)
    interactive = sys.stderr.isatty() and not args.quiet

    def tick(messages: int) -> None:
        if interactive:
            print(f"\rrecording {out}: {messages} messages", end="", file=sys.stderr, flush=True)

    try:
        result = recorder.run(args.duration, on_tick=tick)
    finally:
        if live is not None:
            live.stop()
            st = live.stats
            print(
                f"live view: served {st.records_served} messages, dropped {st.records_dropped} "
                f"({st.batches_dropped} batches) on the live side only",
                file=sys.stderr,
            )
    if interactive:
        print(file=sys.stderr)
    if not args.quiet:
        print(
            f"recorded {result.messages} messages in {result.seconds:.1f} s to {out} (stopped by {result.stopped_by})"
        )
        if args.summary:
            print(format_info(log_info(out)))
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "record",
        help="record a rig into one MCAP log",
        description="Open every device of RIG.yaml and record until --duration or Ctrl-C/SIGTERM; "
        "the log is finished cleanly either way and never overwrites an existing file.",
    )
    p.add_argument("rig", help="rig file (YAML)")
    p.add_argument("--out", "-o", help="output log (default: <rig>-<UTC time>.mcap in output.directory)")
    p.add_argument("--duration", "-d", type=float, help="seconds to record (default: until interrupted)")
    p.add_argument("--summary", action="store_true", help="print `sov info` of the log at the end")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.add_argument(
        "--live",
        action="store_true",
        help="also serve what is recorded to Foxglove (WebSocket; needs foxglove-sdk); live drops never touch the log",
    )
    p.add_argument("--live-port", type=int, default=8765, help="live view port (default 8765; 0: any free port)")
    p.add_argument("--live-host", default="127.0.0.1", help="live view address (0.0.0.0: reachable from a laptop)")
    p.set_defaults(func=run)
