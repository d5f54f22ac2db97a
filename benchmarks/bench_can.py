"""Tire CAN decoding beside bare cantools, and the CPU cost of recording 3200 Hz over the virtual bus.

    python benchmarks/bench_can.py [--frames 20000] [--seconds 5]

1. The same frames go through ``cantools`` ``Database.decode_message`` (what any DBC user
   would write), through sovkit's decode step alone (``CanTireLayout.decode``: cantools bits,
   DBC scaling to counts) and through the whole ``TireCanProtocol`` (decode, clock model, loss
   check, Imu + raw CDR encoding, records). Printed: frames/s and the ratio whole/cantools.
2. A Recorder with a TireCanDriver on python-can's virtual bus records a fake tire at
   3200 Hz (FD layout, 9 samples per frame) into MCAP; the CPU time of the driver thread and
   of the writer thread is read from their per-thread clocks over a steady window.
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
import uuid
from pathlib import Path

import can
import cantools
import numpy as np

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.recorder import Recorder
from sovkit.drivers.tire.can_protocol import CanTireLayout, TireCanProtocol, packaged_dbc
from sovkit.sim.fakes.can import BusSink, FakeCanTire

T0 = 1_800_000_000_000_000_000


def frames(layout: CanTireLayout, n: int, rate: float) -> list[tuple[can.Message, int]]:
    """n frames of the layout with device times at ``rate`` and host times 0.2 ms later."""
    rng = np.random.default_rng(0)
    per = layout.slots
    period_ns = 1e9 / rate
    out = []
    for k in range(n):
        t_first = k * per * period_ns
        ticks = int(t_first // layout.time_tick_ns)
        counts = rng.integers(-4000, 4000, size=(per, 3))
        period_raw = round(period_ns / layout.period_tick_ns) if layout.period_tick_ns else None
        data = layout.encode(ticks, period_raw, counts)
        msg = can.Message(arbitration_id=layout.frame_id, is_extended_id=False, is_fd=layout.is_fd, data=data)
        out.append((msg, T0 + int(t_first + (per - 1) * period_ns) + 200_000))
    return out


def best_of(fn: object, repeat: int = 3) -> float:
    """Best wall time of ``fn()`` over ``repeat`` runs."""
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        fn()  # type: ignore[operator]
        times.append(time.perf_counter() - t)
    return min(times)


def bench_decode(n: int) -> None:
    db = cantools.database.load_file(str(packaged_dbc()))
    assert isinstance(db, cantools.database.can.Database)
    print(f"1. decode {n} frames (best of 3)")
    print(
        f"   {'layout':<22} {'cantools decode_message':>24} {'sovkit decode only':>20} {'sovkit TireCanProtocol':>24}"
        f" {'sovkit/cantools':>16}"
    )
    for fd, rate in ((False, 500.0), (True, 3200.0)):
        layout = CanTireLayout.load(None, None, fd=fd)
        batch = frames(layout, n, rate)

        raw = [(m.arbitration_id, bytes(m.data)) for m, _ in batch]

        def bare(raw: list[tuple[int, bytes]] = raw) -> None:
            decode = db.decode_message
            for ident, data in raw:
                decode(ident, data)

        def ours(
            batch: list[tuple[can.Message, int]] = batch,
            layout: CanTireLayout = layout,
            fd: bool = fd,
            rate: float = rate,
        ) -> None:
            p = TireCanProtocol(layout, wheel="fr", fd=fd, rate=rate)
            records = p.feed_many(batch) + p.flush(batch[-1][1])
            assert len(records) == len(batch) * (1 + layout.slots)

        def decode_only(raw: list[tuple[int, bytes]] = raw, layout: CanTireLayout = layout) -> None:
            for _, data in raw:
                layout.decode(data)  # cantools bits + DBC scaling to counts, no stamping or encoding

        t_bare, t_dec, t_ours = best_of(bare), best_of(decode_only), best_of(ours)
        name = f"{layout.message.name} ({layout.slots}/frame)"
        print(
            f"   {name:<22} {n / t_bare:>17,.0f} fr/s {n / t_dec:>13,.0f} fr/s {n / t_ours:>17,.0f} fr/s"
            f" {t_bare / t_ours:>16.2f}"
        )
        per = n * layout.slots
        print(
            f"   {'':<22} {per / t_bare:>12,.0f} samples/s {per / t_dec:>8,.0f} samples/s"
            f" {per / t_ours:>12,.0f} samples/s"
        )


def thread_cpu(thread: threading.Thread) -> float:
    """CPU seconds a thread has used so far."""
    assert thread.ident is not None
    return time.clock_gettime(time.pthread_getcpuclockid(thread.ident))


def bench_record(seconds: float) -> None:
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    rig = parse_rig(
        {
            "rig": "bench-can",
            "output": {"compression": "zstd"},
            "devices": {
                "tire_fr": {
                    "kind": "tire-can",
                    "interface": "virtual",
                    "channel": channel,
                    "wheel": "fr",
                    "fd": True,
                    "rate": 3200,
                }
            },
        }
    )
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.mcap"
        recorder = Recorder(rig, out)
        writer = threading.Thread(target=recorder.run, name="bench-writer")
        writer.start()
        driver = recorder.drivers[0]
        while driver.link.bus is None:  # type: ignore[attr-defined]
            time.sleep(0.01)
        layout = driver.protocol.layout  # type: ignore[attr-defined]
        fake = FakeCanTire(BusSink("virtual", channel, fd=True), layout, rate=3200.0)
        fake_thread = threading.Thread(target=fake.run, args=(seconds + 2.5,), name="bench-fake")
        fake_thread.start()
        time.sleep(1.5)  # past the 1 s stamping hold: steady state
        reader = next(t for t in threading.enumerate() if t.name == "sov-tire_fr")
        c0 = (thread_cpu(reader), thread_cpu(writer), thread_cpu(fake_thread), time.process_time())
        w0 = time.perf_counter()
        time.sleep(seconds)
        c1 = (thread_cpu(reader), thread_cpu(writer), thread_cpu(fake_thread), time.process_time())
        wall = time.perf_counter() - w0
        fake_thread.join()
        time.sleep(1.2)
        recorder.request_stop("bench")
        writer.join()
        stats = driver.stats()
        size = out.stat().st_size
    drv, wri, fak, proc = (b - a for a, b in zip(c0, c1, strict=True))
    print(f"\n2. record 3200 Hz (TireAccelFd, 9 samples/frame, ~356 frames/s), virtual bus, {wall:.1f} s window")
    print(f"   driver thread (recv, decode, stamp, encode) {100 * drv / wall:5.1f} % of one core")
    print(f"   writer thread (MCAP, zstd, diagnostics)      {100 * wri / wall:5.1f} % of one core")
    print(f"   recording total                              {100 * (drv + wri) / wall:5.1f} % of one core")
    print(f"   (fake tire thread {100 * fak / wall:.1f} %, whole process {100 * proc / wall:.1f} %)")
    print(f"   samples {stats['samples']}, lost {stats['samples_lost']}, log {size / 1e6:.2f} MB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=20000)
    parser.add_argument("--seconds", type=float, default=5.0)
    args = parser.parse_args()
    print(f"python-can {can.__version__}, cantools {cantools.__version__}")
    bench_decode(args.frames)
    bench_record(args.seconds)


if __name__ == "__main__":
    main()
