"""Soak: `sov record` of a simulated rig at the paper's rates for --minutes, one fault of each kind.

The rig: a 500 Hz frame-v1 serial tire (fr) and a 20 Hz NMEA receiver on ptys, a 500 Hz CAN
tire (fl) on python-can's ``udp_multicast`` (loopback only), and a 30 fps 1280x720 fake
camera on a folder of JPEGs; the fakes run in this process, `sov record` in a child. Faults
at fixed fractions of the run: the serial tire's cable pulled for 2 s (0.2), garbage bytes
before its frames for 0.2 s (0.4), one CAN bus-off error frame (0.6), three slow fsyncs of
0.8 s (``output.fsync_delays``, ~0.8: the flush index is estimated at two per second).

Measures and prints (``--json``: one JSON object instead): the recorder child's RSS
(``/proc/PID/status`` VmRSS every 10 s) at minute 5 (or the first sample of the second
half on shorter runs) and at the end, its peak and its growth, with the C heap in use and
free that the recorder itself reports in ``/diagnostics`` at those moments; per fault what the
recorder counted; raw loss per device (serial bytes, NMEA sentences, CAN frames the fakes
handed to the OS up to the log time of the device's newest raw record in the log, minus
those in the log read with ``mcap``'s reader; what was sent after it, while the recording
was ending, is listed apart); the sizes of
every list and the largest counter in the session summary. It asserts nothing.

Run: python benchmarks/soak_record.py [--minutes 60] [--json] [--out-dir DIR]
(an hour writes ~8.7 GB; on a machine shared with other jobs put DIR on a tmpfs, so that
their disk traffic does not stall the recorder's fsyncs, and delete it after.)
"""

from __future__ import annotations

import argparse
import io
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import threading
import time
from array import array
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from PIL import Image

from sovkit.acquisition.config import parse_rig
from sovkit.schemas.raw import decode_chunk
from sovkit.sim.fakes.can import CanFaults, FakeCanTire
from sovkit.sim.fakes.can_sinks import BusSink
from sovkit.sim.fakes.gnss import FakeGnss
from sovkit.sim.fakes.tire import FakeTire, TireFaults
from sovkit.timebase import now_ns

FAULTS = {"unplug": 0.2, "garbage": 0.4, "bus_off": 0.6, "slow_disk": 0.8}
RSS_PERIOD_S = 10.0
HEAP_KEYS = ("rss_bytes", "heap_in_use_bytes", "heap_free_bytes")


def jpeg_folder(folder: Path, n: int = 30) -> int:
    """``n`` 1280x720 road-like JPEGs (a gradient, stripes and mild noise); their mean size."""
    folder.mkdir()
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:720, 0:1280]
    sizes = []
    for k in range(n):
        base = 90 + 60 * (y / 720) + 10 * np.sin((x + 40 * k) / 23.0)
        rgb = np.clip(base[..., None] + rng.normal(0, 5, (720, 1280, 3)), 0, 255).astype(np.uint8)
        buf = io.BytesIO()
        Image.fromarray(rgb).save(buf, "JPEG", quality=80)
        (folder / f"{k:04d}.jpg").write_bytes(buf.getvalue())
        sizes.append(len(buf.getvalue()))
    return sum(sizes) // n


class Counted:
    """Count what a fake handed over successfully, with when: ``wrap(obj, name, size)`` replaces obj.name."""

    def __init__(self) -> None:
        self.times = array("q")
        self.sizes = array("q")
        self.lock = threading.Lock()

    def until(self, t_ns: int) -> int:
        """Units handed over up to host time ``t_ns``."""
        with self.lock:
            k = int(np.searchsorted(np.frombuffer(self.times, dtype=np.int64), t_ns, side="right"))
            return int(np.frombuffer(self.sizes, dtype=np.int64)[:k].sum())

    def wrap(self, obj: Any, name: str, size: Any) -> None:
        inner = getattr(obj, name)

        def counted(data: Any, *a: Any, **k: Any) -> Any:
            t = now_ns()  # before the write: a reader's receive time is always later
            ok = inner(data, *a, **k)
            if ok:
                with self.lock:
                    self.times.append(t)
                    self.sizes.append(size(data))
            return ok

        setattr(obj, name, counted)


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def lists_and_counters(obj: Any, path: str = "") -> tuple[dict[str, int], tuple[str, int]]:
    """Every list's length by path, and the largest integer counter, in a summary's JSON."""
    lists: dict[str, int] = {}
    top = ("", 0)
    if isinstance(obj, dict):
        for k, v in obj.items():
            sub, t = lists_and_counters(v, f"{path}.{k}" if path else str(k))
            lists.update(sub)
            top = max(top, t, key=lambda p: p[1])
    elif isinstance(obj, list):
        lists[path] = len(obj)
    elif isinstance(obj, int) and not isinstance(obj, bool):
        top = (path, obj)
    return lists, top


def run(minutes: float, out_dir: Path) -> dict[str, Any]:
    seconds = minutes * 60
    links = out_dir / "links"
    links.mkdir()
    frame_mean = jpeg_folder(out_dir / "frames")
    r = random.Random(os.getpid())
    group, port = f"ff01::5ac:{r.randrange(1, 0xFFFF):x}", r.randrange(40000, 60000)
    slow_index = int(FAULTS["slow_disk"] * seconds * 2)
    rig_data = {
        "rig": "soak",
        "output": {
            "compression": "zstd",
            "flush_seconds": 0.5,
            "min_free_bytes": 1 << 30,
            "fsync_delays": [0.0] * slow_index + [0.8, 0.8, 0.8],
        },
        "devices": {
            "tire_fr": {"kind": "tire-serial", "port": str(links / "tire_fr"), "wheel": "fr", "rate": 500},
            "tire_fl": {
                "kind": "tire-can",
                "wheel": "fl",
                "interface": "udp_multicast",
                "channel": group,
                "rate": 500,
                "options": {"port": port},
            },
            "gnss": {"kind": "nmea-serial", "port": str(links / "gnss"), "baud": 115200},
            "front": {
                "kind": "camera",
                "backend": "fake",
                "device": str(out_dir / "frames"),
                "width": 1280,
                "height": 720,
                "fps": 30,
            },
        },
    }
    rig_path = out_dir / "rig.yaml"
    rig_path.write_text(yaml.safe_dump(rig_data))
    layout = parse_rig(rig_data).devices["tire_fl"].layout()  # type: ignore[union-attr]

    faults_fr = TireFaults(unplug_at=FAULTS["unplug"] * seconds, unplug_for=2.0)
    tire = FakeTire(links / "tire_fr", rate=500, faults=faults_fr)
    gnss = FakeGnss(links / "gnss", rate=20)
    can_tire = FakeCanTire(
        BusSink("udp_multicast", group, port=port), layout, rate=500, faults=CanFaults()
    )  # its bus-off time is set when it starts
    sent = {"tire_fr": Counted(), "gnss": Counted(), "tire_fl": Counted()}
    sent["tire_fr"].wrap(tire.pty, "write", len)
    sent["gnss"].wrap(gnss, "_write", lambda d: bytes(d).count(b"$"))
    sent["tire_fl"].wrap(can_tire.sink, "send", lambda m: 1)  # tire frames and the bus-off error frame
    threads = [threading.Thread(target=f.run, daemon=True) for f in (tire, gnss)]
    for t in threads:
        t.start()
    while not ((links / "tire_fr").exists() and (links / "gnss").exists()):
        time.sleep(0.05)

    out = out_dir / "soak.mcap"
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "sovkit.tools.cli", "record", str(rig_path), "--out", str(out),
         "--duration", str(seconds), "-q"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    while not out.exists() and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(1.0)  # the CAN driver's bus is open: udp_multicast reaches only a listening bus
    can_start = time.monotonic() - t0
    can_tire.faults = CanFaults(bus_off_at=FAULTS["bus_off"] * seconds - can_start)  # from the fake's own start
    can_thread = threading.Thread(target=can_tire.run, daemon=True)
    can_thread.start()

    rss: list[tuple[float, int]] = []
    garbage_at = FAULTS["garbage"] * seconds
    garbage_done = False
    next_rss = 0.0
    while proc.poll() is None:
        el = time.monotonic() - t0
        if el >= next_rss:
            try:
                rss.append((el, rss_kib(proc.pid)))
            except OSError:
                break
            next_rss += RSS_PERIOD_S
        if not garbage_done and el >= garbage_at:
            tire.faults = TireFaults(unplug_at=faults_fr.unplug_at, unplug_for=2.0, garbage_every=1)
            time.sleep(0.2)
            tire.faults = faults_fr
            garbage_done = True
        time.sleep(0.05)
    stdout, stderr = proc.communicate()
    wall = time.monotonic() - t0
    for f in (tire, gnss, can_tire):
        f.stop()
    for t in (*threads, can_thread):
        t.join(timeout=10)

    logged = {"tire_fr": 0, "gnss": 0, "tire_fl": 0}
    last = {"tire_fr": 0, "gnss": 0, "tire_fl": 0}  # log time of the device's newest raw record
    topic_device = {"/tire/fr/raw": "tire_fr", "/gnss/nmea": "gnss", "/tire/fl/raw": "tire_fl"}
    counts: dict[str, int] = {}
    heap: list[tuple[float, dict[str, int]]] = []  # the recorder's own figures from /diagnostics
    decode_diag = None
    with out.open("rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.topic == "/diagnostics":
                decode_diag = decode_diag or DecoderFactory().decoder_for("cdr", schema)
                for st in decode_diag(message.data).status:
                    if st.name == "sov: recorder":
                        kv = {v.key: v.value for v in st.values}
                        if "heap_in_use_bytes" in kv:
                            heap.append((message.log_time / 1e9, {k: int(kv[k]) for k in HEAP_KEYS}))
            if channel.topic in topic_device:
                dev = topic_device[channel.topic]
                last[dev] = max(last[dev], message.log_time)
            if channel.topic == "/tire/fr/raw":
                logged["tire_fr"] += len(decode_chunk(message.data)[1])
            elif channel.topic == "/gnss/nmea":
                logged["gnss"] += 1
        metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    summary = metadata.get("sov_session_summary", {})
    devices = json.loads(summary.get("devices", "{}"))
    drops = json.loads(summary.get("drops", "{}"))
    logged["tire_fl"] = counts.get("/tire/fl/raw", 0)
    counters = {
        n: {k: v for k, v in d.items() if not k.startswith("disk") and not k.endswith("_ns")}
        for n, d in devices.items()
    }
    lists, top = lists_and_counters(counters)
    sent_units = {k: c.until(last[k]) for k, c in sent.items()}  # what a reader could have had before the end

    def at(minute: float) -> tuple[float, int]:
        return min(rss, key=lambda p: abs(p[0] - minute * 60)) if rss else (0.0, 0)

    ref_t = 300.0 if seconds > 600 else seconds / 2
    ref = min((p for p in rss if p[0] >= ref_t), key=lambda p: p[0], default=at(0))
    after = [k for t, k in rss if t >= ref[0]]
    peak_after = max(after, default=0)
    heap_ref = heap_end = {}
    if heap:
        h0 = heap[0][0]
        heap_ref = min(heap, key=lambda p: abs(p[0] - h0 - ref[0]))[1]
        heap_end = heap[-1][1]
    fr, fl = devices.get("tire_fr", {}), devices.get("tire_fl", {})
    rec = devices.get("recorder", {})
    return {
        "minutes": minutes,
        "wall_s": round(wall, 1),
        "exit": proc.returncode,
        "stderr": stderr.strip()[-400:],
        "verdict": next((ln for ln in stdout.splitlines() if ln.startswith("verdict")), ""),
        "load_average": os.getloadavg(),
        "log_mb": round(out.stat().st_size / 1e6, 1),
        "camera_frame_kb": frame_mean // 1000,
        "messages": counts,
        "drops": drops,
        "raw_sent": sent_units,
        "raw_sent_after_the_last_logged": {k: c.until(2**62) - sent_units[k] for k, c in sent.items()},
        "raw_logged": logged,
        "raw_loss": {k: sent_units[k] - logged[k] for k in logged},
        "devices": devices,
        "rss_mb": {
            "reference_at_s": round(ref[0]),
            "reference": round(ref[1] / 1024, 1),
            "end": round(rss[-1][1] / 1024, 1) if rss else 0,
            "peak_after_reference": round(peak_after / 1024, 1),
            "peak": round(max(k for _, k in rss) / 1024, 1) if rss else 0,
            "growth_pct": round(100 * (peak_after - ref[1]) / ref[1], 1) if ref[1] else None,
            "samples": len(rss),
            **{f"{k.removesuffix('_bytes')}_reference": round(v / 2**20, 1) for k, v in heap_ref.items()},
            **{f"{k.removesuffix('_bytes')}_end": round(v / 2**20, 1) for k, v in heap_end.items()},
        },
        "faults": {
            "unplug": {k: fr.get(k) for k in ("reconnects", "gaps", "samples_lost")},
            "garbage": {k: v for k, v in fr.items() if any(w in k for w in ("garbage", "crc", "reject"))},
            "bus_off": {k: fl.get(k) for k in ("bus_off", "recoveries", "reconnects", "samples_lost")},
            "slow_disk": {
                "fsync_index": slow_index,
                **{k: rec.get(k) for k in ("flush_seconds_max", "flushes", "dropped") if k in rec},
            },
        },
        "summary_lists": lists,
        "largest_counter": {"path": top[0], "value": top[1]},
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=60.0, help="length of the recording (default 60)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--out-dir", type=Path, help="keep the log and rig here (default: a temporary directory)")
    args = ap.parse_args()
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if args.out_dir is not None:
        args.out_dir.mkdir(parents=True, exist_ok=False)
        res = run(args.minutes, args.out_dir)
    else:
        with tempfile.TemporaryDirectory() as d:
            res = run(args.minutes, Path(d))
    if args.json:
        print(json.dumps(res, indent=2))
        return
    r = res["rss_mb"]
    print(f"soak {res['minutes']:g} min ({res['wall_s']} s wall), exit {res['exit']}, {res['verdict']}")
    print(f"  log {res['log_mb']} MB; camera frames {res['camera_frame_kb']} kB; load average {res['load_average']}")
    print(f"  messages {res['messages']}; queue drops {res['drops']}")
    print(f"  raw sent {res['raw_sent']}, logged {res['raw_logged']}, loss {res['raw_loss']}")
    print(
        f"  RSS {r['reference']} MB at {r['reference_at_s']} s, {r['end']} MB at the end, peak {r['peak']} MB, "
        f"growth after the reference {r['growth_pct']} % ({r['samples']} samples)"
    )
    if "heap_in_use_reference" in r:
        print(
            f"  C heap in use {r['heap_in_use_reference']} -> {r['heap_in_use_end']} MB, "
            f"free {r['heap_free_reference']} -> {r['heap_free_end']} MB (the recorder's /diagnostics)"
        )
    for name, outcome in res["faults"].items():
        print(f"  fault {name} at {FAULTS[name]:.0%}: {outcome}")
    print(f"  summary lists {res['summary_lists']}; largest counter {res['largest_counter']}")
    if res["stderr"]:
        print(f"  stderr: {res['stderr']}")


if __name__ == "__main__":
    main()
