"""Issue 11, fault 5 on python-can's virtual bus: a 1 s host stall on a u16 10 µs counter is a stall."""

from __future__ import annotations

import uuid
from pathlib import Path

import pytest

from sovkit.sim.fakes.can import BusSink, CanFaults, FakeCanTire
from tests.test_tire_can_bus import RecorderThread, can_rig, check_against_truth, read_log, session_anchors


@pytest.mark.realtime
def test_one_second_stall_on_the_classic_counter_is_not_a_reset(tmp_path: Path) -> None:
    channel = f"sov-{uuid.uuid4().hex[:8]}"
    out = tmp_path / "stall.mcap"
    rec = RecorderThread(can_rig(interface="virtual", channel=channel, rate=500.0), out)
    layout = rec.recorder.drivers[0].protocol.layout  # type: ignore[attr-defined]
    assert layout.time_wrap == 1 << 16 and layout.time_tick_ns == 10_000  # wraps every 655 ms
    # 1 s of frames held back (a host stall, a busy hub), then delivered in one burst
    faults = CanFaults(jitter_ms=1.0, stall_at=1.2, stall_for=1.0, counter_start=65536 - 20_000)
    fake = FakeCanTire(BusSink("virtual", channel), layout, rate=500.0, faults=faults, seed=5)
    report = fake.run(3.5)
    stats = rec.finish()
    log = read_log(out)
    assert stats["resets"] == 0
    assert stats["samples_lost"] == 0 and stats["late_frames"] == 0
    # every sample once, in order, stamped within 1 ms of its truth (STAMP_LIMIT_NS): the stalled ones too
    n = check_against_truth(report.__dict__, log, stats, session_anchors(log))
    assert n > 0.95 * 500 * 3.5
