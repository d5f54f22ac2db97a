"""``sov record RIG.yaml --out FILE.mcap [--duration S]``."""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from sovkit.acquisition.config import RigConfig, check_environment, load_rig
from sovkit.acquisition.recorder import Recorder, RecordingResult, Status
from sovkit.acquisition.recover import unfinished_logs
from sovkit.acquisition.session import manifest_path
from sovkit.acquisition.summary import topic_problems
from sovkit.errors import ConfigError
from sovkit.tools.info import format_info, log_info
from sovkit.tools.keys import KeyLabels
from sovkit.tools.status import StatusView

if TYPE_CHECKING:
    from sovkit.acquisition.live import FoxgloveLive
    from sovkit.acquisition.online import OnlinePredictor

EPILOG = """\
exit codes:
  0  complete: every record received is in the log and no device reported a problem
  1  error before or instead of recording (bad rig, device missing, log exists)
  3  degraded: nothing was lost by the recorder, but a device had gaps, CRC/checksum errors
     or reconnects, or the disk guard ended the drive early
  4  lost data: records were shed from the full writer queue, or a write error (disk full,
     file size limit, I/O error) cut the log; the file is still readable (sov info, sov recover)

keys while recording (on a terminal): 1-9 road type (the rig's labels.road_types), d day,
n night, space event marker, ? help.
"""


def default_name(rig: str) -> str:
    """``<rig>-YYYYmmddTHHMMSSZ.mcap``: one timestamped log per drive."""
    return f"{rig}-{datetime.now(UTC).strftime('%Y%m%dT%H%M%SZ')}.mcap"


def offer_recovery(directory: Path) -> None:
    """Print the command that repairs each unfinished log in ``directory`` (never touches them)."""
    for path in unfinished_logs(directory):
        fixed = path.with_name(path.stem + ".recovered.mcap")
        print(
            f"sov record: {path} is unfinished (crash or power loss); repair a copy with: "
            f"sov recover {path} --out {fixed}",
            file=sys.stderr,
        )


def silence_output() -> None:
    """Point stdout and stderr at /dev/null once a reader has gone (a closed pipe, a hung-up terminal)."""
    devnull = os.open(os.devnull, os.O_WRONLY)
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            os.dup2(devnull, stream.fileno())
    os.close(devnull)


def guarded(show: Callable[[Status], None]) -> Callable[[Status], None]:
    """The status view, silenced (never raising) from the first failed write on."""
    failed = False

    def update(status: Status) -> None:
        nonlocal failed
        if failed:
            return
        try:
            show(status)
        except OSError:
            failed = True
            silence_output()

    return update


def online_predictor(args: argparse.Namespace, rig: RigConfig) -> OnlinePredictor | None:
    """``--predict RUN``: the run loaded (torch only now) and warmed up, for the rig's first tire and camera."""
    if not args.predict:
        return None
    from sovkit.configtools import to_dict
    from sovkit.vtsyn.runtime import require_torch

    require_torch("sov record --predict", ("torch", "torchvision", "PIL"))
    from sovkit.vtsyn.live.model import build_predictor, check_run
    from sovkit.vtsyn.live.worker import ModelProcess

    check_run(Path(args.predict))
    if args.every_m < 0:
        raise ConfigError(f"--every-m {args.every_m}: need >= 0 (metres between keyframes; 0: every frame)")
    wheels = sorted(str(getattr(c, "wheel", "")) for c in rig.devices.values() if c.kind.startswith("tire"))
    cameras = sorted(n for n, c in rig.devices.items() if c.kind == "camera")
    if not wheels or not cameras:
        raise ConfigError(f"--predict needs a tire and a camera in the rig (have {sorted(rig.devices)})")
    model = ModelProcess(args.predict, threads=args.threads, nice=args.model_nice, device=args.device,
                         sampler=args.sampler, steps=args.steps, classifier=args.classifier)  # fmt: skip
    predictor = build_predictor(model, to_dict(rig.geometry), wheels[0], cameras[0], every_m=args.every_m)
    predictor.seed_latency(model.warm)
    predictor.closers.append(model.close)
    if not args.quiet:
        print(f"--predict {model.model_id}: {model.sampler} {model.steps} steps, {model.warm[-1]:.0f} ms per "
              f"keyframe (warm-up); wheel {wheels[0]}, camera {cameras[0]}, lever arm {predictor.lever_m:.2f} m",
              file=sys.stderr)  # fmt: skip
    return predictor


def run(args: argparse.Namespace) -> int:
    """Record until the duration passes, Ctrl-C / SIGTERM, the disk guard or a write error."""
    rig, text = load_rig(args.rig)
    check_environment(rig)  # before the live view or a recovery offer (the Recorder checks again)
    out = Path(args.out) if args.out else Path(rig.output.directory) / default_name(rig.rig)
    offer_recovery(out.parent if str(out.parent) else Path("."))
    live = None
    if args.live:
        from sovkit.acquisition.live import FoxgloveLive

        live = FoxgloveLive(host=args.live_host, port=args.live_port)
    recorder = Recorder(rig, out, rig_text=text, listener=live, online=online_predictor(args, rig))
    if live is not None:
        try:
            live.start(recorder.topic_specs())  # every channel before a client can connect (see FoxgloveLive.start)
        except BaseException:
            if recorder.online is not None:
                recorder.online.stop()  # the model process started above
            raise
        print(f"live view: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)", file=sys.stderr, flush=True)
    view = StatusView(rig, live=False if args.quiet else None) if not args.quiet else None
    keys = None
    if view is not None:
        recorder.add_listener(view.gnss)
        keys = KeyLabels(recorder, rig.labels.road_types, view.note)

    def take_keys() -> None:  # once the drive has started: a key typed before would precede the start label
        if keys is not None and view is not None and keys.start(sys.stdin):
            view.note(keys.help())

    try:
        result = recorder.run(args.duration, on_tick=guarded(view.update) if view is not None else None,
                              on_start=take_keys)  # fmt: skip
    finally:
        if recorder.online is not None:
            recorder.online.stop()  # (again, after a recording: a no-op) ends the model process in any case
        try:
            close_views(keys, view, live)
        except OSError:  # the terminal or pipe is gone; the log is finished, the exit code still counts
            silence_output()
    try:
        report(args, rig, out, result)
    except OSError:
        silence_output()
    assert result.summary is not None
    return result.summary.exit_code


def close_views(keys: KeyLabels | None, view: StatusView | None, live: FoxgloveLive | None) -> None:
    """Restore the terminal, end the status view and the live view (with its counts)."""
    if keys is not None:
        keys.stop()
    if view is not None:
        view.close()
    if live is not None:
        live.stop()
        st = live.stats
        print(
            f"live view: served {st.records_served} messages, dropped {st.records_dropped} "
            f"({st.batches_dropped} batches) on the live side only",
            file=sys.stderr,
        )


def report(args: argparse.Namespace, rig: RigConfig, out: Path, result: RecordingResult) -> None:
    """The error line, the per-topic table, the verdict and the files."""
    summary = result.summary
    assert summary is not None
    if result.error:
        print(f"sov record: {result.error}", file=sys.stderr)
    if not args.quiet or summary.exit_code:
        tops = {f"/tire/{c.wheel}/accel" if c.kind.startswith("tire") else "": n for n, c in rig.devices.items()}
        topics_of = {n: t for t, n in tops.items() if t}
        print(summary.format(topic_problems(result.devices, topics_of)))
        files = ", ".join(str(p) for p in result.files)
        print(
            f"recorded {result.messages} messages in {result.seconds:.1f} s to {files} (stopped by {result.stopped_by})"
        )
        if args.summary:
            split = rig.output.splits
            print(format_info(log_info([p for p in result.files if p != manifest_path(out)] if split else out)))


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "record",
        help="record a rig into one MCAP log (or a session of parts)",
        description="Open every device of RIG.yaml and record until --duration, Ctrl-C/SIGTERM or the disk guard; "
        "the log is finished cleanly either way and never overwrites an existing file. Raw device bytes are on disk "
        "within output.flush_seconds; a full writer queue sheds camera frames first, then decoded topics, never raw "
        "bytes, and counts every drop. With output.split_bytes/split_seconds the drive is written as "
        "<name>_0000.mcap, ... and <name>.session.json.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("rig", help="rig file (YAML)")
    p.add_argument("--out", "-o", help="output log (default: <rig>-<UTC time>.mcap in output.directory)")
    p.add_argument("--duration", "-d", type=float, help="seconds to record (default: until interrupted)")
    p.add_argument("--summary", action="store_true", help="print `sov info` of the log at the end")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success (problems still)")
    p.add_argument(
        "--live",
        action="store_true",
        help="also serve what is recorded to Foxglove (WebSocket; needs foxglove-sdk); live drops never touch the log",
    )
    p.add_argument("--live-port", type=int, default=8765, help="live view port (default 8765; 0: any free port)")
    p.add_argument("--live-host", default="127.0.0.1", help="live view address (0.0.0.0: reachable from a laptop)")
    g = p.add_argument_group("online synesthesia (needs sovkit[train])")
    g.add_argument("--predict", metavar="RUN", help="a `sov train all` run: predict each keyframe's tactile window "
                   "before the wheel gets there (/vtsyn/predicted), score it once crossed (/vtsyn/score)")  # fmt: skip
    g.add_argument("--every-m", type=float, default=2.0, help="keyframe spacing in metres (default 2)")
    g.add_argument("--steps", type=int, help="DDIM steps (default: the run's sample.steps)")
    g.add_argument("--sampler", choices=["ddim", "ddpm"], help="default: the run's sample.sampler")
    g.add_argument("--classifier", metavar="CLF", help="a `sov train classifier` run: its verdict in each score")
    g.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where the model runs (default cpu)")
    g.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    g.add_argument("--model-nice", type=int, default=0, metavar="N", help="nice of the model's process (default 0;"
                   " 10: the recorder's threads first on an overloaded CPU, at the cost of deadlines)")  # fmt: skip
    p.set_defaults(func=run)
