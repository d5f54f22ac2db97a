"""``sov predict LOG --run RUN --out LOG2``: score a vtSyn run on a logged drive, as the recorder does live."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Iterator, Sequence
from pathlib import Path

from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.writer import LogWriter
from sovkit.alignment.streams import load_streams
from sovkit.errors import ConfigError, LogExistsError
from sovkit.record import Record, TopicSpec

REPLACED = ("/vtsyn/predicted", "/vtsyn/score")
BATCH = 200  # messages fed at a time (in file order, as the recorder would have got them)


def copy_batches(reader: LogReader, writer: LogWriter) -> Iterator[Sequence[Record]]:
    """The log's messages, copied into ``writer`` and yielded in batches."""
    batch: list[Record] = []
    for ch, msg in reader.messages():
        if ch.topic in REPLACED:
            continue  # a log recorded with --predict: its own predictions are replaced, not mixed in
        writer.register(TopicSpec(ch.topic, reader.contents.schema_name(ch.id), ch.message_encoding))
        batch.append(Record(ch.topic, msg.log_time, msg.publish_time, msg.data, msg.sequence))
        if len(batch) >= BATCH:
            writer.write_many(batch)
            yield batch
            batch = []
    writer.write_many(batch)
    yield batch


def run(args: argparse.Namespace) -> int:
    """Copy LOG to --out with /vtsyn/predicted and /vtsyn/score added; print the drive's totals."""
    from sovkit.vtsyn.runtime import require_torch, set_threads

    require_torch("sov predict", ("torch", "torchvision", "PIL"))
    from sovkit.vtsyn.eval.log_report import PREDICT_METADATA
    from sovkit.vtsyn.live.model import LiveModel, build_predictor

    out = Path(args.out)
    if args.every_m < 0:
        raise ConfigError(f"--every-m {args.every_m}: need >= 0 (metres between keyframes; 0: every frame)")
    if out.exists():
        raise LogExistsError(f"{out} exists already, not overwriting.")
    set_threads(args.threads)
    model = LiveModel.from_run(
        args.run, device=args.device, sampler=args.sampler, steps=args.steps, classifier=args.classifier
    )
    streams = load_streams(args.log)
    predictor = build_predictor(model, streams.geometry, streams.wheel, streams.camera, every_m=args.every_m,
                                realtime=False)  # fmt: skip
    for t, (road, light) in zip(streams.label_t.tolist(), streams.labels, strict=True):
        predictor.aligner.add_label(t, road, light)  # a simulated log's labels come from /sim/truth
    reader = LogReader(args.log)
    with LogWriter(out) as writer:
        for spec in predictor.specs():
            writer.register(spec)
        predictor.publish = writer.write_many
        predictor.run_offline(copy_batches(reader, writer))
        for name, data in reader.contents.metadata.items():
            if name != PREDICT_METADATA:
                writer.add_metadata(name, data)
        writer.add_metadata(PREDICT_METADATA, {"run": str(Path(args.run).resolve()), "model": model.model_id,
                                               "counters": json.dumps(predictor.stats.as_dict())})  # fmt: skip
        for a in reader.contents.attachments:
            writer.add_attachment(a.name, a.media_type, a.data, a.log_time)
    if not args.quiet:
        print(predictor.stats.line())
        print(f"wrote {out} (sov evaluate --log {out})", file=sys.stderr)
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "predict",
        help="score a vtSyn run on a logged drive as `sov record --predict` does live",
        description="Replay LOG (`sov record`, `sov simulate` or `sov replay` output) through the online "
        "predictor: each keyframe's window is predicted from its image, the realised window is cut with the "
        "streaming alignment, and both go into a copy of the log as /vtsyn/predicted and /vtsyn/score (latency "
        "= the model's time; a log recorded with --predict has its own replaced). Report: `sov evaluate --log LOG2`.",
    )
    p.add_argument("log", help="the logged drive (MCAP)")
    p.add_argument("--run", required=True, help="a `sov train all` run directory")
    p.add_argument("--out", "-o", required=True, help="the copy with predictions and scores (never overwritten)")
    p.add_argument("--classifier", metavar="CLF", help="a `sov train classifier` run: its verdict in each score")
    p.add_argument("--every-m", type=float, default=2.0, help="keyframe spacing in metres (default 2)")
    p.add_argument("--sampler", choices=["ddim", "ddpm"], help="default: the run's sample.sampler")
    p.add_argument("--steps", type=int, help="DDIM steps (default: the run's sample.steps)")
    p.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="default cpu")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--quiet", "-q", action="store_true", help="print nothing on success")
    p.set_defaults(func=run)
