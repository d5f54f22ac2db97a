"""Alignment throughput: a 1-hour simulated drive, beside merely reading its topics.

Prints:
  1. reading the tactile stream (vectorised reader) vs mcap-ros2-support's generic decoder;
  2. reading every topic alignment needs (the same decoding alignment does) vs the whole
     alignment of the log (one core), ratio;
  3. `sov align --workers 2` vs 1 on several logs (hard links to the same drive; speedup).

The drives are simulated once into benchmarks/out/ (64x36 camera frames: alignment copies
JPEG bytes and never decodes them, so the image size does not change its cost).

Run: python benchmarks/bench_align.py [--hours 1] [--logs 4]
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from sovkit.alignment.dataset import SplitParams
from sovkit.alignment.mcap_fast import read_topics
from sovkit.alignment.pipeline import align_log, align_logs
from sovkit.alignment.streams import STREAM_TOPICS, stream_fields
from sovkit.alignment.windows import WindowParams

OUT = Path(__file__).parent / "out"
FIELDS = stream_fields("fr")


def simulated(name: str, seconds: float) -> Path:
    path = OUT / f"{name}.mcap"
    if not path.exists():
        OUT.mkdir(exist_ok=True)
        print(f"simulating {seconds:.0f} s into {path} (once) ...", flush=True)
        t = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "sovkit.tools.cli",
                "simulate",
                "--out",
                str(path),
                "--duration",
                str(seconds),
                "--width",
                "64",
                "--height",
                "36",
                "--single-thread",
                "-q",
            ],
            check=True,
        )
        print(f"  {time.perf_counter() - t:.0f} s", flush=True)
    return path


def cpu(fn):  # type: ignore[no-untyped-def]
    t = time.process_time()
    out = fn()
    return time.process_time() - t, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--logs", type=int, default=4, help="logs for the --workers comparison")
    args = ap.parse_args()
    big = simulated(f"drive-{args.hours:g}h", args.hours * 3600)
    params = WindowParams()

    t_tac, log = cpu(lambda: read_topics(big, ["/tire/fr/accel"], fields=FIELDS))
    n_tac = len(log.topics["/tire/fr/accel"])
    sample = 30_000
    with big.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        t = time.process_time()
        for i, _ in enumerate(reader.iter_decoded_messages(topics=["/tire/fr/accel"])):
            if i + 1 >= sample:
                break
        t_generic = time.process_time() - t
    t_read, log = cpu(lambda: read_topics(big, STREAM_TOPICS, fields=FIELDS))
    frames = len(log.topics["/camera/front/image/compressed"])
    t_align, pairs = cpu(lambda: align_log(big, params))
    print(
        f"drive: {args.hours:g} h, {n_tac:,} tactile samples, {frames:,} camera frames, "
        f"{big.stat().st_size / 1e6:.0f} MB"
    )
    print(f"tactile stream read (vectorised)        {n_tac / t_tac:12,.0f} samples/s ({t_tac:.2f} s)")
    generic = sample / t_generic
    print(f"mcap-ros2-support generic decoder       {generic:12,.0f} samples/s   ratio {n_tac / t_tac / generic:.0f}x")
    print(f"read every topic alignment needs        {t_read:8.2f} s")
    print("align the log (read + odometry + windows + JPEG copy)")
    print(
        f"                                        {t_align:8.2f} s   align/read = {t_align / t_read:.2f}  "
        f"({len(pairs.rows):,} pairs, {sum(pairs.rejected.values()):,} rejected keyframes)"
    )

    logs = []
    for i in range(args.logs):  # same content, different files: the workers' throughput on big logs
        link = OUT / f"drive-{args.hours:g}h-copy{i}.mcap"
        if not link.exists():
            os.link(big, link)
        logs.append(link)
    times = {}
    for workers in (1, 2):
        with tempfile.TemporaryDirectory() as d:
            t = time.perf_counter()
            align_logs(logs, Path(d) / "ds", params, SplitParams(), workers=workers)
            times[workers] = time.perf_counter() - t
    print(
        f"{args.logs} logs of {args.hours:g} h: --workers 1 {times[1]:.1f} s, --workers 2 {times[2]:.1f} s, "
        f"speedup {times[1] / times[2]:.2f}x (wall clock, 2 cores)"
    )
    if "--clean" in sys.argv:
        shutil.rmtree(OUT)


if __name__ == "__main__":
    main()
