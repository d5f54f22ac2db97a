"""CPU cost of reading an slcan adapter: python-can's ``slcanBus`` beside sovkit's ``SlcanBus``.

    python benchmarks/slcan_read.py [--frames 3000]

A fake slcan adapter (``SlcanAdapter`` on a pty, a FIFO large enough to hold every frame)
is filled with tire frames (classic 8-byte at 500 Hz layout, FD 64-byte 9-sample layout);
then each bus reads them all with ``recv``. Printed per layout and bus: µs of process CPU
per frame, frames/s, and the ratio python-can / sovkit, in the same run. The CPU a tire
takes is that per-frame cost times its frame rate (500/s classic, 356/s at 3200 Hz FD).
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np
from can.interfaces.slcan import slcanBus

from sovkit.drivers.links.slcan import SlcanBus
from sovkit.drivers.tire.can_protocol import CanTireLayout
from sovkit.sim.fakes.can_sinks import SlcanAdapter


def read_all(bus_cls: type[slcanBus], fd: bool, frames: int, where: Path) -> tuple[int, float, float]:
    """(frames read, CPU s, wall s) for ``bus_cls`` reading ``frames`` queued frames."""
    lay = CanTireLayout.load(None, None, fd=fd)
    adapter = SlcanAdapter(where, fifo_bytes=1 << 28)
    adapter.open()
    stop = threading.Event()

    def serve() -> None:  # the adapter answers commands and moves its FIFO into the pty
        while not stop.is_set():
            adapter.poll()
            time.sleep(0.0005)

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    bus = bus_cls(channel=str(where), sleep_after_open=0.05, bitrate=500_000, fd=fd)
    try:
        while not adapter.ready():
            time.sleep(0.01)
        counts = np.zeros((lay.slots, 3), dtype=np.int16)
        for k in range(frames):
            data = lay.encode(k, 312 if fd else None, counts)
            adapter.send(
                can.Message(
                    arbitration_id=lay.frame_id, is_extended_id=lay.is_extended, is_fd=fd, bitrate_switch=fd, data=data
                )
            )
        cpu0, wall0, got = time.process_time(), time.perf_counter(), 0
        while got < frames and bus.recv(1.0) is not None:
            got += 1
        return got, time.process_time() - cpu0, time.perf_counter() - wall0
    finally:
        stop.set()
        server.join()
        bus.shutdown()
        adapter.close()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=3000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        for fd, name in ((False, "classic 8 B"), (True, "FD 64 B")):
            cost = {}
            for cls in (slcanBus, SlcanBus):
                got, cpu, wall = read_all(cls, fd, args.frames, Path(tmp) / f"tty_{fd}_{cls.__name__}")
                cost[cls] = cpu / got
                print(
                    f"{name:11s} {cls.__module__ + '.' + cls.__name__:32s} {got:6d} frames  "
                    f"{cpu / got * 1e6:8.1f} µs CPU/frame  {got / wall:9.0f} frames/s"
                )
            print(f"{name:11s} python-can / sovkit CPU per frame: {cost[slcanBus] / cost[SlcanBus]:.0f}x")


if __name__ == "__main__":
    main()
