"""`sov record` of the whole simulated rig at paper rates: CPU, memory, latency to disk, loss, headroom.

Prints, for `sov fake rig` of the packaged default scenario (500 Hz serial tire, 20 Hz RTK
GNSS, 30 fps 1280x720 camera) recorded by `sov record` in a child process for --seconds
(default 60):

* CPU share of the recorder process (user+sys / wall, from the child's rusage; 100 % = one
  core; its start-up and finish included) and its peak RSS (VmHWM); with the simulated
  camera (``backend: fake, device: sim:...``) the road renderer runs inside the recorder
  process and is part of both;
* latency from receive to a durable file, per raw record (``*/raw``, ``*/nmea``): from its
  ``log_time`` (host time the driver read the bytes; the fakes' pty adds ~0.1 ms before that)
  to the first moment the log file's size covered the end of the chunk holding it, seen by
  this process polling ``st_size`` every 1 ms; the writer fsyncs right after writing a chunk
  (its slowest flush+fsync is in /diagnostics), so this is the time to the fsync call, with
  1 ms resolution; median and p99;
* loss: the log's tire samples against the fake's report (delivered samples whose true
  time lies inside the recorded span), and the queue's drop counts;
* headroom: the same record with more and faster serial tires and a bigger camera
  (SWEEP points, --sweep-seconds each), zero loss or not per point; the sweep's camera
  is the fake backend on a folder of the main run's road frames resized (the simulator's
  renderer runs inside the recorder process and cannot render 1080p in real time on 2
  cores, which would measure the renderer, not the recorder);
* the bare `mcap` writer on the same messages (payloads read back from the log, written
  with `mcap.writer.Writer`, zstd, same chunk size) against the recorder's own write rate.

Run: python benchmarks/bench_record.py [--seconds 60] [--sweep-seconds 15] [--no-sweep]
"""

from __future__ import annotations

import argparse
import io
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.records import Channel, Chunk, ChunkIndex, MessageIndex
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from PIL import Image

from sovkit.acquisition.reader import LogReader
from sovkit.schemas.registry import decoder
from sovkit.sim.scenario import packaged_scenario

SWEEP = [  # (serial tires, Hz each, camera width, height, fps)
    (1, 500, 1280, 720, 30),  # the paper's rates again, without the renderer
    (2, 1000, 1280, 720, 30),
    (4, 1000, 1920, 1080, 30),
    (4, 2000, 1920, 1080, 60),
    (4, 3200, 3840, 2160, 30),
]


def sov(*args: str) -> list[str]:
    return [sys.executable, "-m", "sovkit.tools.cli", *args]


class SizeWatch:
    """Poll a file's size every 1 ms: (monotonic ns, size) at each change."""

    def __init__(self, path: Path) -> None:
        self.path, self.events = path, [(0, 0)]
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        last = 0
        while not self._stop.is_set():
            try:
                size = self.path.stat().st_size
            except FileNotFoundError:
                size = 0
            if size != last:
                self.events.append((time.monotonic_ns(), size))
                last = size
            time.sleep(0.001)

    def stop(self) -> None:
        self._stop.set()
        self._t.join()


class PeakRss:
    """The child's VmHWM (KiB), read every 0.1 s from /proc until it exits."""

    def __init__(self, pid: int) -> None:
        self.path, self.kib = Path(f"/proc/{pid}/status"), 0
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                for line in self.path.read_text().splitlines():
                    if line.startswith("VmHWM:"):
                        self.kib = max(self.kib, int(line.split()[1]))
            except (OSError, ValueError):
                return
            time.sleep(0.1)

    def stop(self) -> int:
        self._stop.set()
        self._t.join()
        return self.kib


def raw_latencies(path: Path, events: list[tuple[int, int]], real0: int, mono0: int) -> np.ndarray:
    """Per raw record: ns from log_time to the first size poll covering its chunk's end."""
    chunks: list[dict[int, list[int]]] = []  # per chunk: channel -> log times
    indexes: list[ChunkIndex] = []
    raw_channels: set[int] = set()
    with path.open("rb") as f:
        for rec in StreamReader(f, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                chunks.append({})
            elif isinstance(rec, MessageIndex) and chunks:
                chunks[-1][rec.channel_id] = [t for t, _ in rec.records]
            elif isinstance(rec, ChunkIndex):
                indexes.append(rec)
            elif isinstance(rec, Channel) and (rec.topic.endswith("/raw") or rec.topic.endswith("/nmea")):
                raw_channels.add(rec.id)
    ev_t = np.array([t for t, _ in events], dtype=np.int64)
    ev_size = np.array([s for _, s in events], dtype=np.int64)
    out = []
    for msgs, idx in zip(chunks, indexes, strict=True):
        end = idx.chunk_start_offset + idx.chunk_length
        k = int(np.searchsorted(np.maximum.accumulate(ev_size), end))
        if k >= len(ev_t):
            continue
        durable_host = real0 + (int(ev_t[k]) - mono0)
        for ch, times in msgs.items():
            if ch in raw_channels:
                out += [durable_host - t for t in times]
    return np.array(out, dtype=np.int64)


def record(
    tmp: Path, scenario: dict[str, Any], seconds: float, tag: str, camera_folder: Path | None = None
) -> dict[str, Any]:
    sc = tmp / f"{tag}.yaml"
    sc.write_text(yaml.safe_dump(scenario))
    rig = tmp / f"{tag}-rig.yaml"
    reports = tmp / f"{tag}-reports"
    fake = subprocess.Popen(
        sov("fake", "rig", str(sc), "--rig-out", str(rig), "--lead", "0.5", "--report", str(reports)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
    )
    while not rig.exists():
        if fake.poll() is not None:
            raise SystemExit(f"sov fake rig failed: {fake.stderr.read().decode() if fake.stderr else ''}")
        time.sleep(0.05)
    if camera_folder is not None:  # pre-rendered JPEGs: the recorder's camera path without the renderer's cost
        data = yaml.safe_load(rig.read_text())
        cam = scenario["camera"]
        data["devices"]["front"].update(
            backend="fake",
            device=str(camera_folder),
            width=cam["width"],
            height=cam["height"],
            fps=cam["fps"],
            loop=True,
        )
        rig = tmp / f"{tag}-rig-folder.yaml"
        rig.write_text(yaml.safe_dump(data))
    out = tmp / f"{tag}.mcap"
    watch = SizeWatch(out)
    t0 = time.monotonic()
    proc = subprocess.Popen(sov("record", str(rig), "--out", str(out), "--duration", str(seconds), "-q"))
    hwm = PeakRss(proc.pid)
    _, status, ru = os.wait4(proc.pid, 0)  # this child's own CPU time
    proc.returncode = os.waitstatus_to_exitcode(status)
    wall = time.monotonic() - t0
    watch.stop()
    fake.send_signal(signal.SIGTERM)
    fake.communicate(timeout=120)
    reader = LogReader(out)
    counts: dict[str, int] = {}
    payload = 0
    for ch, m in reader.messages():
        counts[ch.topic] = counts.get(ch.topic, 0) + 1
        payload += len(m.data)
    meta = reader.contents.metadata
    session, summary = meta["sov_session"], meta["sov_session_summary"]
    real0, mono0 = int(session["timebase_anchor_realtime_ns"]), int(session["timebase_anchor_monotonic_ns"])
    devices, drops = json.loads(summary["devices"]), json.loads(summary["drops"])
    lost = 0
    for name, st in devices.items():
        if name.startswith("tire"):
            wheel = next(t for t in scenario["tires"] if t["device"] == name)["wheel"]
            report = json.loads((reports / f"{name}.json").read_text())
            lost += int(st.get("samples_lost", 0)) + int(st.get("gaps", 0))
            if counts.get(f"/tire/{wheel}/accel", 0) + drops.get(f"/tire/{wheel}/accel", 0) != st["samples"]:
                lost += 1
            if st["samples"] > int(np.count_nonzero(report["delivered"])):
                lost += 1
    lat = raw_latencies(out, watch.events, real0, mono0)
    return {
        "exit": proc.returncode,
        "wall_s": wall,
        "cpu": (ru.ru_utime + ru.ru_stime) / wall,  # includes its start-up (imports) and finish
        "rss_mb": hwm.stop() / 1024,  # VmHWM (ru_maxrss would include this process's pages copied at fork)
        "counts": counts,
        "drops": drops,
        "lost": lost,
        "frames_dropped_by_camera": devices.get("front", {}).get("frames_dropped", 0),
        "bytes": out.stat().st_size,
        "payload": payload,
        "lat_ms": (np.median(lat) / 1e6, np.percentile(lat, 99) / 1e6, lat.max() / 1e6, len(lat)),
        "path": out,
    }


def bare_mcap(path: Path) -> tuple[float, float, int]:
    """Messages/s and payload MB/s of the bare mcap writer on the log's own messages (pre-encoded)."""
    reader = LogReader(path)
    msgs = [(ch.topic, m.log_time, m.publish_time, m.sequence, m.data) for ch, m in reader.messages()]
    buf = io.BytesIO()
    t = time.process_time()
    w = McapWriter(buf, chunk_size=1 << 20, compression=CompressionType.ZSTD)
    w.start("ros2", "bench")
    chans: dict[str, int] = {}
    for topic, lt, pt, seq, data in msgs:
        cid = chans.get(topic)
        if cid is None:
            sid = w.register_schema(topic, "ros2msg", b"")
            cid = chans[topic] = w.register_channel(topic, "cdr", sid)
        w.add_message(cid, lt, data, pt, seq)
    w.finish()  # type: ignore[no-untyped-call]
    dt = time.process_time() - t
    return len(msgs) / dt, sum(len(m[4]) for m in msgs) / dt / 1e6, len(msgs)


def jpeg_folder(log: Path, folder: Path, width: int, height: int, n: int = 60) -> Path:
    """``n`` road frames of ``log`` (the renderer's), resized to ``width`` x ``height``, as JPEG files."""
    folder.mkdir()
    dec = decoder("sensor_msgs/msg/CompressedImage")
    frames = [m.data for ch, m in LogReader(log).messages() if ch.topic == "/camera/front/image/compressed"]
    for i, payload in enumerate(frames[-n:]):
        img = Image.open(io.BytesIO(bytes(dec(payload).data))).resize((width, height))
        img.save(folder / f"{i:04d}.jpg", quality=85)
    return folder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seconds", type=float, default=60.0, help="main record length (default 60)")
    ap.add_argument("--sweep-seconds", type=float, default=15.0)
    ap.add_argument("--no-sweep", action="store_true")
    args = ap.parse_args()
    base = yaml.safe_load(packaged_scenario("default").read_text())
    base.setdefault("tires", [{"wheel": "fr", "device": "tire_fr", "rate": 500.0}])
    print(f"load average before: {os.getloadavg()}; cores: {os.cpu_count()}")
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        r = record(tmp, base, args.seconds, "paper")
        c = r["counts"]
        med, p99, mx, n = r["lat_ms"]
        print(f"paper rates (500 Hz tire, 20 Hz GNSS, 30 fps 1280x720), {r['wall_s']:.1f} s wall, exit {r['exit']}:")
        cpu, rss, size = 100 * r["cpu"], r["rss_mb"], r["bytes"] / 1e6
        print(f"  recorder CPU {cpu:.0f} % of one core, peak RSS {rss:.0f} MB, {size:.0f} MB log")
        print(f"  receive -> durable file, raw records: median {med:.0f} ms, p99 {p99:.0f} ms, max {mx:.0f} ms (n={n})")
        print(
            f"  messages: tire {c.get('/tire/fr/accel', 0)}, frames {c.get('/camera/front/image/compressed', 0)}, "
            f"fix {c.get('/gnss/fix', 0)}; queue drops {sum(r['drops'].values())}; tire accounting errors {r['lost']}; "
            f"camera source frames dropped {r['frames_dropped_by_camera']}"
        )
        rate, mbps, nmsg = bare_mcap(r["path"])
        own, own_mb = sum(c.values()) / args.seconds, r["payload"] / args.seconds / 1e6
        print(
            f"  bare mcap writer on the same {nmsg} messages (one core): {rate:.0f} msg/s, {mbps:.0f} MB/s "
            f"= {rate / own:.0f}x / {mbps / own_mb:.0f}x what was recorded ({own:.0f} msg/s, {own_mb:.1f} MB/s)"
        )
        if not args.no_sweep:
            print(f"headroom sweep ({args.sweep_seconds:g} s each; serial tires):")
            for tires, hz, w, h, fps in SWEEP:
                sc = dict(base)
                sc["geometry"] = {
                    "gnss_antenna": {"x": 0.0, "y": 0.0},
                    "cameras": {"front": {"x": 1.9, "y": 0.0, "height": 1.35, "pitch_deg": 30.0}},
                    "wheels": {
                        "fr": {"x": 1.35, "y": -0.78},
                        "fl": {"x": 1.35, "y": 0.78},
                        "rr": {"x": -1.35, "y": -0.78},
                        "rl": {"x": -1.35, "y": 0.78},
                    },
                }
                wheels = ["fr", "fl", "rr", "rl"]
                sc["tires"] = [
                    {"wheel": wh, "device": f"tire_{wh}", "rate": float(hz), "synth_rate": max(10_000.0, 8.0 * hz)}
                    for wh in wheels[:tires]
                ]
                sc["camera"] = {**base.get("camera", {}), "width": w, "height": h, "fps": fps}
                folder = jpeg_folder(r["path"], tmp / f"jpeg{tires}x{hz}", w, h)
                s = record(tmp, sc, args.sweep_seconds, f"sweep{tires}x{hz}", folder)
                zero = s["lost"] == 0 and not s["drops"]
                med, p99, _, _ = s["lat_ms"]
                rate, mbps, _ = bare_mcap(s["path"])
                frames = s["counts"].get("/camera/front/image/compressed", 0)
                own_mb = s["payload"] / args.sweep_seconds / 1e6
                print(
                    f"  {tires} x {hz} Hz = {tires * hz} samples/s, camera {w}x{h}@{fps:g} "
                    f"= {w * h * fps / 1e6:.0f} Mpx/s "
                    f"({frames} frames of {fps * args.sweep_seconds:.0f}, source drops "
                    f"{s['frames_dropped_by_camera']}): {'zero loss' if zero else 'LOSS'} (queue drops {s['drops']}, "
                    f"tire accounting errors {s['lost']}), CPU {100 * s['cpu']:.0f} %, RSS {s['rss_mb']:.0f} MB, "
                    f"latency median {med:.0f} / p99 {p99:.0f} ms; bare mcap {mbps:.0f} MB/s = {mbps / own_mb:.0f}x "
                    f"the {own_mb:.1f} MB/s recorded"
                )
    print(f"load average after: {os.getloadavg()}")


if __name__ == "__main__":
    main()
