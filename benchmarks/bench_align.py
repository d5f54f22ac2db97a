"""Alignment throughput and memory: a simulated drive, beside merely reading its topics.

Prints:
  1. reading the tactile stream (vectorised reader) vs mcap-ros2-support's generic decoder;
  2. reading every topic alignment needs (the same decoding alignment does) vs the whole
     alignment of the log (one core), ratio;
  3. logs/s and MB/s of `--workers 1`, `--workers 2` and `--scheduler local:2` (a Dask
     LocalCluster) on the same logs, in one run, with the load average; `local:2` twice: the
     first call starts the cluster, the second finds it running (no start-up);
  4. peak RSS of `sov align` over 1 log and over 8 logs of the same length (flat: each log's
     result is committed when it is done, and a log holds one chunk of keyframes at a time).

Logs are identified by content, so the copies of the drive are made distinct by 8 bytes after
the MCAP footer (alignment reads up to the footer). The drive is simulated once into
benchmarks/out/ (64x36 camera frames: alignment copies JPEG bytes and never decodes them).

Run: python benchmarks/bench_align.py [--hours 1] [--logs 8] [--rss-logs 8]
"""

from __future__ import annotations

import argparse
import json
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
from sovkit.alignment.pipeline import align_log
from sovkit.alignment.runner import align_logs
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
    ap.add_argument("--logs", type=int, default=8, help="logs for the --workers / --scheduler comparison")
    ap.add_argument("--rss-logs", type=int, default=8, help="logs for the peak-memory comparison with 1")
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

    copies = [distinct(big, i) for i in range(max(args.logs, args.rss_logs))]
    logs = copies[: args.logs]
    mb = sum(p.stat().st_size for p in logs) / 1e6
    walls = {}
    for label, kw in (
        ("--workers 1", {"workers": 1}),
        ("--workers 2", {"workers": 2}),
        ("--scheduler local:2", {"scheduler": "local:2"}),
        ("  same cluster again", {"scheduler": "local:2"}),
    ):
        with tempfile.TemporaryDirectory() as d:
            load = os.getloadavg()[0]
            t = time.perf_counter()
            align_logs(logs, Path(d) / "ds", params, SplitParams(), **kw)  # type: ignore[arg-type]
            wall = walls[label] = time.perf_counter() - t
        print(
            f"{args.logs} logs of {args.hours:g} h, {label:<20} {wall:7.1f} s  {args.logs / wall:6.3f} logs/s  "
            f"{mb / wall:6.1f} MB/s  x{walls['--workers 1'] / wall:.2f} of --workers 1 "
            f"(wall clock, {os.cpu_count()} shared cores, load average {load:.1f} -> {os.getloadavg()[0]:.1f})",
            flush=True,
        )
    for n in (1, args.rss_logs):
        print(f"peak RSS of `sov align --workers 1` over {n} log(s): {peak_rss(copies[:n]):7.0f} MB")


def distinct(log: Path, i: int) -> Path:
    """A copy of ``log`` with other content (8 bytes after the footer), made once."""
    out = OUT / f"{log.stem}-copy{i}.mcap"
    if not out.exists():
        shutil.copyfile(log, out)
        with out.open("ab") as f:
            f.write(i.to_bytes(8, "little"))
    return out


def peak_rss(logs: list[Path]) -> float:
    """Peak RSS (MB) of a fresh process aligning ``logs`` into a new dataset.

    ``VmHWM`` of the process's own memory: ``ru_maxrss`` keeps the peak of the process image
    before ``exec``, a fork of this benchmark (hundreds of MB after its in-process runs).
    """
    code = (
        "import json, sys, tempfile\n"
        "from sovkit.alignment.runner import align_logs\n"
        "from sovkit.alignment.dataset import SplitParams\n"
        "from sovkit.alignment.windows import WindowParams\n"
        "with tempfile.TemporaryDirectory() as d:\n"
        "    align_logs(json.loads(sys.argv[1]), d + '/ds', WindowParams(), SplitParams())\n"
        "print(next(int(l.split()[1]) for l in open('/proc/self/status') if l.startswith('VmHWM:')))\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", code, json.dumps([str(p) for p in logs])], capture_output=True, text=True, check=True
    )
    return int(proc.stdout.split()[-1]) / 1024

    if "--clean" in sys.argv:
        shutil.rmtree(OUT)


if __name__ == "__main__":
    main()
