"""Tire over CAN through a fake slcan (Lawicel) adapter on a pty, read by python-can's own slcan bus.

`sov fake tire --slcan-link PATH` runs in its own process, like a USB-CAN adapter; the
recorder opens PATH with ``interface: slcan`` exactly as it would open /dev/ttyACM0.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from can.interfaces.slcan import slcanBus

from sovkit.drivers.links.can import CanLink
from sovkit.drivers.links.slcan import SlcanBus
from sovkit.drivers.tire.can_protocol import CanTireLayout
from sovkit.schemas.can_frame import FD_FRAME_SCHEMA, FRAME_SCHEMA
from sovkit.sim.fakes.can_sinks import SlcanAdapter, lawicel_line
from tests.conftest import FakeProcess
from tests.test_tire_can_bus import RecorderThread, can_rig, check_against_truth, read_log, session_anchors

SLCAN_OPTIONS = {"sleep_after_open": 0.05}  # python-can waits 2 s by default for boards that reset on open


@pytest.fixture
def fake_adapter(tmp_path: Path) -> Iterator[Any]:
    """Factory: `sov fake tire --slcan-link` with extra args; killed at teardown."""
    procs: list[FakeProcess] = []

    def start(*extra: str) -> FakeProcess:
        link, report = tmp_path / "ttyACM_can", tmp_path / "fake.json"
        p = FakeProcess(["fake", "tire", "--slcan-link", str(link), "--report", str(report), *extra], link, report)
        procs.append(p)
        return p

    yield start
    for p in procs:
        p.kill()


@pytest.mark.realtime
@pytest.mark.parametrize(("fd", "rate"), [(False, 500.0), (True, 3200.0)], ids=["classic-500Hz", "fd-3200Hz"])
def test_slcan_pty_every_sample_once_stamps_and_faults(
    fake_adapter: Any, tmp_path: Path, fd: bool, rate: float
) -> None:
    args = [
        "--rate",
        str(rate),
        "--seconds",
        "3",
        "--jitter-ms",
        "2",
        "--drop-every",
        "31",
        "--bad-dlc-every",
        "59",
        "--unknown-every",
        "23",
        "--drift-ppm",
        "-40",
    ]
    fake = fake_adapter(*args, *(["--fd", "--counter-start-us", str((1 << 32) - 1_500_000)] if fd else []))
    out = tmp_path / "slcan.mcap"
    rec = RecorderThread(
        can_rig(interface="slcan", channel=str(fake.link), fd=fd, rate=rate, options=SLCAN_OPTIONS), out
    )
    report = fake.wait()
    stats = rec.finish()
    log = read_log(out)

    n = check_against_truth(report, log, stats, session_anchors(log))
    assert n > 0.7 * rate * 3
    assert stats["bad_dlc"] == len(report["frames_bad_dlc"]) > 0
    assert stats["unknown_id"] == report["unknown_frames"] > 0
    assert stats["resets"] == 0 and stats["decode_errors"] == 0 and stats["recv_errors"] == 0
    assert stats["late_frames"] == 0 and stats["repaired_frames"] == 0  # no corrupted line reached it
    assert report["adapter_bytes_lost"] == 0  # the report is exact: nothing left in the fake's FIFO
    assert log["raw_schema"] == (FD_FRAME_SCHEMA if fd else FRAME_SCHEMA)
    assert len(log["raw"]) == stats["frames"]
    if fd:
        tire = [f for f in log["raw"] if f.arbitration_id == 0x376]
        assert tire and all(f.is_fd and f.brs and len(f.data) == f.dlc for f in tire)
        assert sum(f.dlc == 48 for f in tire) == len(report["frames_bad_dlc"])  # the short ones, kept raw


@pytest.mark.realtime
def test_adapter_unplugged_and_replugged_reconnects_and_counts_the_gap(fake_adapter: Any, tmp_path: Path) -> None:
    fake = fake_adapter(
        "--rate",
        "500",
        "--seconds",
        "3.2",
        "--jitter-ms",
        "1",
        "--unplug-at",
        "1.3",
        "--unplug-for",
        "0.8",
        "--drop-every",
        "50",
    )
    out = tmp_path / "unplug.mcap"
    rig = can_rig(interface="slcan", channel=str(fake.link), rate=500.0, bitrate=250000, options=SLCAN_OPTIONS)
    rec = RecorderThread(rig, out)
    report = fake.wait()
    stats = rec.finish()
    log = read_log(out)

    check_against_truth(report, log, stats, session_anchors(log))
    assert report["adapter_bytes_lost"] == 0  # the fake's FIFO was read out before the cable went
    assert stats["reconnects"] == 1 and stats["disconnects"] >= 1  # (+1 when the fake ends first)
    # python-can's slcan bus configured the adapter twice (start, reconnect): close, 250 kbit/s, open
    assert [c for c in report["host_commands"] if c in ("C", "S5", "O")][:3] == ["C", "S5", "O"]
    assert report["host_commands"].count("S5") == 2
    assert len(report["frames_undelivered"]) > 0.6 * 500 * 0.8  # the unplug really cost frames
    gap = np.diff(log["seqs"]).max()
    assert gap > 0.6 * 500 * 0.8  # ... and they show as a sequence gap in the log


def test_a_host_that_falls_behind_loses_whole_frames_never_part_of_a_line(tmp_path: Path) -> None:
    """Stress pass 26 (loaded): the fake wrote what the full pty took and dropped the rest of the
    line, so the next line was spliced onto a partial one and parsed as a frame (slcan lines have
    no checksum) with a wild counter. Like a real adapter it now queues whole lines in a FIFO and
    drops whole frames when that is full."""
    lay = CanTireLayout.load(None, None, fd=True)
    frames = [
        can.Message(
            arbitration_id=lay.frame_id,
            is_extended_id=lay.is_extended,
            is_fd=True,
            bitrate_switch=True,
            data=lay.encode(k * 2813, 312, np.full((9, 3), k, dtype=np.int16)),
        )
        for k in range(600)
    ]
    adapter = SlcanAdapter(tmp_path / "ttyACM0", fifo_bytes=4096)
    adapter.open()
    host = os.open(tmp_path / "ttyACM0", os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    got = b""
    try:
        os.write(host, b"C\rS6\rO\r")
        deadline = time.monotonic() + 5
        while not adapter.ready() and time.monotonic() < deadline:
            adapter.poll()
        assert adapter.ready()
        accepted = [lawicel_line(m) for m in frames if adapter.send(m)]  # the host reads nothing meanwhile
        assert adapter.frames_overflowed == len(frames) - len(accepted) > 0
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline:  # now it reads everything
            adapter.poll()
            try:
                chunk = os.read(host, 65536)
            except BlockingIOError:
                chunk = b""
            got += chunk
            if not chunk and adapter.queued_bytes == 0 and adapter.unread() == 0:
                break
            time.sleep(0.002)
    finally:
        os.close(host)
        adapter.close()
    received = [line + b"\r" for line in got.split(b"\r") if line]  # (the commands' answers are empty)
    assert received == accepted  # whole lines, in order: every accepted frame, nothing spliced


@pytest.mark.parametrize("bus_cls", [slcanBus, SlcanBus], ids=["python-can", "sovkit"])
def test_chunked_slcan_read_gets_what_python_cans_gets(tmp_path: Path, bus_cls: type[slcanBus]) -> None:
    """sovkit's SlcanBus only replaces python-can's byte-by-byte read (40-110x the CPU per frame,
    benchmarks/slcan_read.py); every kind of line parses the same, also when it arrives in pieces."""
    frames = [
        can.Message(arbitration_id=0x375, is_extended_id=False, data=bytes(range(8))),
        can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, data=b"\x01\x02"),
        can.Message(arbitration_id=0x123, is_extended_id=False, is_remote_frame=True, dlc=4),
        can.Message(arbitration_id=0x12345, is_extended_id=True, is_remote_frame=True, dlc=2),
        can.Message(arbitration_id=0x376, is_extended_id=False, is_fd=True, bitrate_switch=True, data=bytes(64)),
        can.Message(arbitration_id=0x376, is_extended_id=False, is_fd=True, data=bytes(range(12))),
        can.Message(arbitration_id=0x1F00, is_extended_id=True, is_fd=True, bitrate_switch=True, data=bytes(20)),
        can.Message(arbitration_id=0x1F01, is_extended_id=True, is_fd=True, data=bytes(range(48))),
    ]
    stream = b"".join(lawicel_line(m) for m in frames)
    adapter = SlcanAdapter(tmp_path / "ttyACM0")
    adapter.open()
    stop = threading.Event()

    def serve() -> None:
        while not stop.is_set():
            adapter.poll()
            time.sleep(0.001)

    server = threading.Thread(target=serve, daemon=True)
    server.start()
    bus = bus_cls(channel=str(tmp_path / "ttyACM0"), sleep_after_open=0.05, bitrate=500_000, fd=True)
    try:
        deadline = time.monotonic() + 5
        while not adapter.ready() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert adapter.ready()
        for cut in (7, 41, 150, 260):  # in pieces, cut inside lines: the rest comes 20 ms later
            stream_part, stream = stream[:cut], stream[cut:]
            adapter.pty.write(stream_part)
            time.sleep(0.02)
        adapter.pty.write(stream)
        got = []
        while len(got) < len(frames):
            msg = bus.recv(2.0)
            assert msg is not None, f"only {len(got)} of {len(frames)} frames"
            got.append(msg)
    finally:
        stop.set()
        server.join()
        bus.shutdown()
        adapter.close()
    for sent, rec in zip(frames, got, strict=True):
        assert rec.equals(sent, timestamp_delta=None, check_channel=False), (sent, rec)


def test_a_rig_with_interface_slcan_reads_with_the_chunked_bus_and_batches_buffered_lines(tmp_path: Path) -> None:
    adapter = SlcanAdapter(tmp_path / "ttyACM0")
    adapter.open()
    link = CanLink(interface="slcan", channel=str(tmp_path / "ttyACM0"), name="tire_fr", options=SLCAN_OPTIONS)
    link.open()
    try:
        assert type(link.bus) is SlcanBus
        deadline = time.monotonic() + 5
        while not adapter.ready() and time.monotonic() < deadline:
            adapter.poll()
        frames = [can.Message(arbitration_id=0x375, is_extended_id=False, data=bytes([k] * 8)) for k in range(40)]
        adapter.pty.write(b"".join(lawicel_line(m) for m in frames))  # one burst: one read takes it all
        link.max_batch = 16
        got: list[can.Message] = []
        stop = threading.Event()

        def on_batch(batch: list[tuple[can.Message, int]]) -> None:
            got.extend(m for m, _ in batch)
            if len(got) >= len(frames):
                stop.set()

        reader = threading.Thread(target=link.run, args=(on_batch, stop), daemon=True)
        reader.start()
        reader.join(timeout=5)
        stop.set()
        # batches of 16 from the bus's buffer: the port never wakes again for the lines it holds
        assert [m.data for m in got] == [m.data for m in frames]
    finally:
        link.close()
        adapter.close()


@pytest.mark.realtime
def test_bytes_without_a_line_end_are_rejected_counted_and_do_not_grow_the_buffer(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """Issue 30 item 12: the line buffer grew with every byte until a line end (8 MiB here)."""
    import tracemalloc

    adapter = SlcanAdapter(tmp_path / "ttyACM0")
    adapter.open()
    stop = threading.Event()
    frame = can.Message(arbitration_id=0x375, is_extended_id=False, data=bytes(range(8)))
    garbage = b"t" + b"7" * (8 << 20)  # starts like a frame, never ends
    stream = garbage + b"\r" + lawicel_line(frame)  # made before tracemalloc starts

    def serve() -> None:
        while not adapter.ready() and not stop.is_set():
            adapter.poll()
            time.sleep(0.001)
        view = memoryview(stream)
        while view and not stop.is_set():
            n = adapter.pty.write_some(view)
            view = view[n:]
            if not n:
                time.sleep(0.0005)

    link = CanLink(interface="slcan", channel=str(tmp_path / "ttyACM0"), name="tire_fr", options=SLCAN_OPTIONS)
    link.open()
    bus = link.bus
    assert isinstance(bus, SlcanBus)
    server = threading.Thread(target=serve, daemon=True)
    tracemalloc.start()
    try:
        server.start()
        got = None
        deadline = time.monotonic() + 60
        while got is None:
            assert time.monotonic() < deadline, "the frame after the endless line never arrived"
            got = bus.recv(1.0)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
        stop.set()
        server.join(10)
        link.close()
        adapter.close()
    assert got.equals(frame, timestamp_delta=None, check_channel=False)  # the line after it is whole
    assert peak < 2 << 20, f"{peak / 2**20:.1f} MiB allocated while reading"
    assert bus.rejected_lines == 1 and bus.rejected_bytes == len(garbage) + 1
    assert link.rejected_lines == 1  # kept after close (the tire-can driver's stats: rejected_lines)
    assert any("no line end" in r.getMessage() for r in caplog.records)
