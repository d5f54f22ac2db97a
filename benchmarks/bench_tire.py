"""Tire path throughput and recorder CPU, beside the libraries it builds on.

Prints:
  1. frame-v1 decoder throughput (samples/s);
  2. the whole tire path on one core: bytes -> decoded -> clock-mapped -> Imu CDR encoded
     -> written to MCAP (zstd), samples/s (plus the raw-chunk topic, as recorded);
  3. references on the same messages: the bare `mcap` writer given pre-encoded messages,
     foxglove-sdk's Rust MCAP writer (when installed: `sovkit[live]`; it cannot set
     publish_time or sequence, see docs/recording.md), and mcap-ros2-support's generic
     serializer + writer; ratios printed;
  4. the CPU of a `sov record` child process (utime + stime from /proc/PID/stat) while it
     records the fake tire at 3200 Hz through a real pty, after its start-up.

All throughputs are CPU time of this process (time.process_time), so a busy machine slows
them less than wall time would; the path and the writers are each the best of ``--repeat``
runs (default 3), in the same process; compare the ratios of one run.

Run: python benchmarks/bench_tire.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros2.writer import Writer as Ros2Writer

try:
    from sovkit.acquisition import heap
except ImportError:  # the code before issue 30 (it can be measured too)
    heap = None  # type: ignore[assignment]
from sovkit.acquisition.writer import LogWriter
from sovkit.configtools import build
from sovkit.drivers.tire.frame import FrameV1Parser, encode_frame_v1
from sovkit.drivers.tire.serial import TireSerialConfig, TireSerialProtocol
from sovkit.schemas.registry import header, msgdef

N_FRAMES = 6000  # x 32 samples = 192 000 samples
N = 32
HOST0 = 1_700_000_000_000_000_000
# the recorder's writer takes a batch every 30 ms (recorder.TAKE_INTERVAL_S): three 10 ms frames at 3200 Hz
FRAMES_PER_TAKE = 3


def make_stream() -> list[tuple[bytes, int]]:
    rng = np.random.default_rng(0)
    out = []
    for k in range(N_FRAMES):
        counts = rng.integers(-4000, 4000, (N, 3)).astype(np.int16)
        data = encode_frame_v1(k, k * N * 312, 312, counts)
        host = HOST0 + (k * N + N - 1) * 312_000 + int(rng.uniform(0, 2e6))
        out.append((data, host))
    return out


def timed(fn) -> float:  # type: ignore[no-untyped-def]
    t0 = time.process_time()
    fn()
    return time.process_time() - t0


def bench_decoder(stream: list[tuple[bytes, int]]) -> float:
    blob = b"".join(d for d, _ in stream)
    chunks = [blob[i : i + 4096] for i in range(0, len(blob), 4096)]

    def run() -> None:
        p = FrameV1Parser()
        for c in chunks:
            p.feed(c)

    return N_FRAMES * N / timed(run)


def bench_path(stream: list[tuple[bytes, int]], tmp: Path, name: str = "path") -> tuple[float, list]:
    cfg = build(TireSerialConfig, {"kind": "tire-serial", "port": "loop://", "wheel": "fr", "rate": 3200})
    records: list = []

    def run() -> None:
        proto = TireSerialProtocol(cfg)
        with LogWriter(tmp / f"{name}.mcap") as w:
            for spec in proto.describe():
                w.register(spec)
            batch: list = []
            for k, (data, host) in enumerate(stream, 1):
                batch += proto.feed(data, host)
                if k % FRAMES_PER_TAKE == 0:
                    w.write_many(batch)
                    batch = []
            w.write_many(batch + proto.flush(stream[-1][1]))

    seconds = timed(run)
    # keep the accel records for the reference writers
    proto = TireSerialProtocol(cfg)
    for data, host in stream:
        records += [r for r in proto.feed(data, host) if r.topic.endswith("accel")]
    records += proto.flush(stream[-1][1])
    return N_FRAMES * N / seconds, records


def bench_bare_mcap(records: list, tmp: Path) -> float:
    def run() -> None:
        with (tmp / "bare.mcap").open("wb") as f:  # (overwritten by each run)
            w = McapWriter(f)
            w.start("ros2", "bench")
            sid = w.register_schema("sensor_msgs/msg/Imu", "ros2msg", msgdef("sensor_msgs/msg/Imu").encode())
            cid = w.register_channel("/tire/fr/accel", "cdr", sid)
            for r in records:
                w.add_message(cid, r.log_time, r.data, r.publish_time, r.sequence)
            w.finish()

    return len(records) / timed(run)


def bench_generic(records: list, tmp: Path) -> float:
    sample = records[: min(len(records), 30000)]
    msgs = [
        {
            "header": header(r.publish_time, "tire_fr"),
            "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            "orientation_covariance": [-1.0] + [0.0] * 8,
            "angular_velocity": {"x": 0.0, "y": 0.0, "z": 0.0},
            "angular_velocity_covariance": [-1.0] + [0.0] * 8,
            "linear_acceleration": {"x": 1.0, "y": 2.0, "z": 3.0},
            "linear_acceleration_covariance": [0.0] * 9,
        }
        for r in sample
    ]

    def run() -> None:
        with (tmp / "generic.mcap").open("wb") as f:
            w = Ros2Writer(f)
            schema = w.register_msgdef("sensor_msgs/msg/Imu", msgdef("sensor_msgs/msg/Imu"))
            for r, m in zip(sample, msgs, strict=True):
                w.write_message("/tire/fr/accel", schema, m, r.log_time, r.publish_time, r.sequence)
            w.finish()

    return len(sample) / timed(run)


def bench_foxglove(records: list, tmp: Path) -> float | None:
    """foxglove-sdk's MCAP writer on the same pre-encoded messages (log_time only); None if not installed."""
    try:
        import foxglove  # optional: sovkit[live]
        from foxglove.mcap import MCAPWriteOptions
    except ImportError:
        return None

    def run() -> None:
        ctx = foxglove.Context()
        schema = foxglove.Schema(
            name="sensor_msgs/msg/Imu", encoding="ros2msg", data=msgdef("sensor_msgs/msg/Imu").encode()
        )
        path = tmp / f"fox{len(list(tmp.glob('fox*.mcap')))}.mcap"  # one file a run
        w = foxglove.open_mcap(path, context=ctx, writer_options=MCAPWriteOptions(profile="ros2"))
        ch = foxglove.Channel("/tire/fr/accel", message_encoding="cdr", schema=schema, context=ctx)
        for r in records:
            ch.log(r.data, log_time=r.log_time)
        w.close()

    return len(records) / timed(run)


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process (all its threads) from /proc/PID/stat."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def bench_recorder_cpu(seconds: float, tmp: Path) -> tuple[float, int]:
    """% of a core used by a `sov record` child recording one fake tire at 3200 Hz, after start-up."""
    link, out = tmp / "tire_fr", tmp / "rec.mcap"
    cli = [sys.executable, "-m", "sovkit.tools.cli"]
    fake = subprocess.Popen(
        [*cli, "fake", "tire", "--link", str(link), "--rate", "3200", "--seconds", str(seconds + 60)],
        stdout=subprocess.DEVNULL,
    )
    while not link.exists():
        time.sleep(0.01)
    rig = tmp / "rig.yaml"
    rig.write_text(f"rig: bench\ndevices:\n  tire_fr: {{kind: tire-serial, port: {link}, wheel: fr, rate: 3200}}\n")
    rec = subprocess.Popen([*cli, "record", str(rig), "--out", str(out), "--quiet"], stdout=subprocess.DEVNULL)
    while not out.exists():  # the CLI's imports and the drivers' start are not the recorder's load
        time.sleep(0.05)
    time.sleep(3.0)  # past the tire's 2 s hold: the accel topic is being written
    c0, w0 = cpu_seconds(rec.pid), time.monotonic()
    time.sleep(seconds)
    c1, w1 = cpu_seconds(rec.pid), time.monotonic()
    rec.send_signal(2)  # SIGINT: a clean end, like Ctrl-C
    rec.wait()
    fake.kill()
    fake.wait()
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    topics = {c.id: c.topic for c in summary.channels.values()}
    counts = {topics[i]: n for i, n in summary.statistics.channel_message_counts.items()}
    return 100.0 * (c1 - c0) / (w1 - w0), counts.get("/tire/fr/accel", 0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=10.0, help="recorder CPU measurement length")
    ap.add_argument("--repeat", type=int, default=3, help="runs of the path and of each writer; the best is shown")
    args = ap.parse_args()
    tune = getattr(heap, "tune", None)  # (absent in the code before issue 33)
    tuned = tune is not None and tune()  # as the recorder does; for every writer measured here alike
    stream = make_stream()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        k = max(1, args.repeat)
        dec = max(bench_decoder(stream) for _ in range(k))
        runs = [bench_path(stream, tmp, f"path{i}") for i in range(k)]
        path, records = max(r for r, _ in runs), runs[0][1]
        bare = max(bench_bare_mcap(records, tmp) for _ in range(k))
        foxes = [bench_foxglove(records, tmp) for _ in range(k)]
        fox = None if foxes[0] is None else max(f for f in foxes if f is not None)
        generic = bench_generic(records, tmp)
        cpu, samples = bench_recorder_cpu(args.seconds, tmp)
    print(f"allocator: {'heap.tune() as in the recorder, for all writers' if tuned else 'default'}")
    print(f"frame-v1 decoder                       {dec:12,.0f} samples/s")
    print("whole tire path (decode+clock+encode+write, accel+raw topics)")
    print(f"                                       {path:12,.0f} samples/s")
    print(f"bare mcap writer, pre-encoded Imu      {bare:12,.0f} messages/s   path/bare = {path / bare:.2f}")
    if fox is not None:
        print(f"foxglove-sdk Rust writer, pre-encoded   {fox:12,.0f} messages/s   fox/bare = {fox / bare:.2f}")
    print(f"mcap-ros2-support generic serializer   {generic:12,.0f} messages/s   path/generic = {path / generic:.1f}x")
    print(f"sov record, one tire at 3200 Hz (pty)  {cpu:11.1f} % of one core ({samples} samples recorded)")
    print(f"  -> four tires at 3200 Hz need about {4 * 3200 / path * 100:.1f} % of a core for the tire path")


if __name__ == "__main__":
    main()
