"""Reconnect storms (issue 30 item 9): a link that opens and fails at once backs off like a failed open.

Through real boundaries: a pty that hangs up as soon as it is opened and is plugged in
again at once (a ttyACM held by ModemManager: the open works, the first read fails), and
python-can's virtual bus carrying bus-off error frames, one every few milliseconds (a
controller that goes bus-off again right after every reopen).
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import numpy as np
import pytest

from sovkit.clock import ClockModel
from sovkit.drivers.links.can import CanLink
from sovkit.drivers.links.health import MAX_EVENTS
from sovkit.drivers.links.serial import SerialLink
from sovkit.drivers.tire.adxl375 import TireCalibration
from sovkit.drivers.tire.can_protocol import CAN_ERR_BUSOFF
from sovkit.drivers.tire.stream import MAX_GAP_LOG, TireSampleStream
from sovkit.sim.fakes.pty import PtyLink


class HangUpDevice:
    """A pty at ``link`` that hangs up as soon as someone opens it, and is plugged in again at once.

    ``serve(pty, index)`` runs while the port is open (the default returns at once: the
    reader's first read fails, like a ttyACM that ModemManager holds). ``opened`` holds
    the monotonic time of each open, ``dropped`` the time of each hang-up.
    """

    def __init__(self, link: Path, serve: Callable[[PtyLink, int], None] | None = None) -> None:
        self.pty = PtyLink(link)
        self.serve = serve or (lambda pty, i: None)
        self.opened: list[float] = []
        self.dropped: list[float] = []
        self.stop = threading.Event()
        self.pty.plug()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.stop.is_set():
            if not self.pty.reader_present:
                time.sleep(0.001)
                continue
            self.opened.append(time.monotonic())
            self.serve(self.pty, len(self.opened) - 1)
            self.pty.unplug()
            self.dropped.append(time.monotonic())
            self.pty.plug()

    def close(self) -> None:
        self.stop.set()
        self.thread.join(10)
        self.pty.unplug()


@pytest.fixture
def device(tmp_path: Path) -> Iterator[Callable[..., HangUpDevice]]:
    made: list[HangUpDevice] = []

    def make(serve: Callable[[PtyLink, int], None] | None = None) -> HangUpDevice:
        made.append(HangUpDevice(tmp_path / "ttyACM0", serve))
        return made[-1]

    yield make
    for d in made:
        d.close()


def run_link(link: SerialLink | CanLink, seconds: float, on_data: Callable[..., None]) -> None:
    """Run the link's read loop in a thread for ``seconds`` of wall time, then stop it."""
    stop = threading.Event()
    t = threading.Thread(target=link.run, args=(on_data, stop), daemon=True)
    t.start()
    stop.wait(seconds)
    stop.set()
    t.join(10)
    assert not t.is_alive()
    link.close()


@pytest.mark.realtime
def test_a_port_that_hangs_up_on_the_first_read_is_reopened_with_growing_delays(
    device: Callable[..., HangUpDevice],
) -> None:
    d = device()
    link = SerialLink(str(d.pty.link), 115200, name="tire_fr", backoff=(0.05, 1.0))
    link.open()
    run_link(link, 3.0, lambda data, host: None)
    n = len(d.opened)
    # waits 0.05, 0.1, 0.2, 0.4, 0.8, 1.0: about 7 opens in 3 s (before: a reopen at once, hundreds)
    assert 3 <= n <= 10, n
    gaps = np.diff(d.opened)
    for i, gap in enumerate(gaps[:5]):  # a wait only ever lasts longer than asked on a busy machine
        assert gap >= 0.9 * 0.05 * 2**i, (i, gaps)
    # every open after the first was a hang-up and a reconnect; the last one may still be in flight
    # at the stop (the device saw the open before the link counted it)
    assert link.disconnects >= n - 2 and link.reconnects >= n - 2, (n, link.disconnects, link.reconnects)


@pytest.mark.realtime
def test_after_a_healthy_stretch_a_hang_up_reconnects_at_once(device: Callable[..., HangUpDevice]) -> None:
    """The wait grows over three hang-ups at once, then starts again after 1 s of data."""

    def serve(pty: PtyLink, i: int) -> None:
        if i == 3:  # a device that works: data for 1.0 s (the link's healthy_s is 0.5)
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                pty.write(b"$GPGGA,x*00\r\n")
                time.sleep(0.01)

    d = device(serve)
    link = SerialLink(str(d.pty.link), 115200, name="tire_fr", backoff=(0.1, 3.0), healthy_s=0.5)
    got: list[int] = []
    link.open()
    stop = threading.Event()
    t = threading.Thread(target=link.run, args=(lambda data, host: got.append(len(data)), stop), daemon=True)
    t.start()
    deadline = time.monotonic() + 30
    while len(d.opened) < 5 and time.monotonic() < deadline and t.is_alive():
        time.sleep(0.01)
    alive = t.is_alive()
    stop.set()
    t.join(10)
    link.close()
    assert len(d.opened) >= 5, (d.opened, list(link.events), alive)  # alive: nothing but DeviceError escapes open
    gaps = np.diff(d.opened)
    assert gaps[0] >= 0.09 and gaps[1] >= 0.18 and gaps[2] >= 0.36, gaps  # 0.1, 0.2, 0.4: growing
    # after the healthy stretch the wait starts again from nothing (it would be 0.8 s)
    assert d.opened[4] - d.dropped[3] < 0.5, (d.opened[4] - d.dropped[3], gaps)
    assert sum(got) > 0


@pytest.mark.realtime
def test_bus_off_right_after_every_reopen_backs_off() -> None:
    channel = f"sov-{uuid.uuid4().hex[:8]}"
    sender = can.Bus(interface="virtual", channel=channel, ignore_config=True, receive_own_messages=False)
    stop_sending = threading.Event()
    err = can.Message(arbitration_id=CAN_ERR_BUSOFF, is_error_frame=True, is_extended_id=False, data=bytes(8))

    def send() -> None:
        while not stop_sending.wait(0.005):
            sender.send(err)

    link = CanLink(interface="virtual", channel=channel, name="tire_fl", bitrate=None, backoff=(0.05, 1.0))
    link.open()
    th = threading.Thread(target=send, daemon=True)
    th.start()
    try:
        run_link(link, 3.0, lambda batch: None)
    finally:
        stop_sending.set()
        th.join(10)
        sender.shutdown()
    # before: a reopen per error frame (hundreds in 3 s)
    assert 2 <= link.recoveries <= 10, link.recoveries
    assert link.reconnects <= 10


def test_link_events_keep_the_newest_and_count_the_rest() -> None:
    link = SerialLink("socket://127.0.0.1:9", 115200, name="gnss")
    for i in range(MAX_EVENTS * 20):
        link._event(f"event {i}")  # what every disconnect and reconnect logs
    assert len(link.events) == MAX_EVENTS
    assert link.events_dropped == MAX_EVENTS * 19
    assert link.events[-1][1] == f"event {MAX_EVENTS * 20 - 1}" and link.events[0][1] == f"event {MAX_EVENTS * 19}"


def test_the_gap_log_keeps_the_newest_gaps_and_counts_the_rest() -> None:
    stream = TireSampleStream("fr", TireCalibration(), ClockModel(tick_ns=1000, wrap_ticks=1 << 32), hold_ns=0)
    counts = np.zeros((10, 3), dtype=np.int16)
    t_us, host = 0, 1_000_000_000
    n_gaps = MAX_GAP_LOG * 5
    for _ in range(n_gaps + 1):  # 10 samples at 2 ms, then 10 missing: one gap per frame
        stream.add(t_us, 2000, counts, host)
        t_us += 40_000
        host += 40_000_000
    assert stream.gaps == n_gaps and stream.samples_lost == 10 * n_gaps
    assert len(stream.gap_log) == MAX_GAP_LOG
    assert stream.gap_log_dropped == n_gaps - MAX_GAP_LOG
    assert stream.gap_log[-1] == (host - 40_000_000, 10)
