"""Sans-I/O tire CAN protocol: python-can Messages in, records out; no bus, no clock but the test's."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, cast

import can
import cantools
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sovkit.drivers.tire.adxl375 import G0, LSB_G
from sovkit.drivers.tire.can_protocol import CanSignals, CanTireLayout, LayoutError, TireCanProtocol, packaged_dbc
from sovkit.record import Record
from sovkit.schemas.can_frame import CanFdFrameCodec, CanFrameCodec
from sovkit.schemas.imu import ImuCodec

USER_DBC = Path(__file__).parent / "data" / "can" / "user_tire.dbc"
T0 = 1_800_000_000_000_000_000  # host ns of the first sample
LATENCY = 150_000  # constant part of the synthetic receive latency


def load_db(path: Path) -> cantools.database.can.Database:
    db = cantools.database.load_file(str(path))
    assert isinstance(db, cantools.database.can.Database)
    return db


def classic() -> CanTireLayout:
    return CanTireLayout.load(None, None, fd=False)


def fd_layout() -> CanTireLayout:
    return CanTireLayout.load(None, None, fd=True)


def msg(layout: CanTireLayout, data: bytes, **kw: Any) -> can.Message:
    return can.Message(
        arbitration_id=layout.frame_id, is_extended_id=layout.is_extended, is_fd=layout.is_fd, data=data, **kw
    )


def accel(records: list[Record], wheel: str = "fr") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    acc = [r for r in records if r.topic == f"/tire/{wheel}/accel"]
    stamps, values = ImuCodec(f"tire_{wheel}").decode([r.data for r in acc])
    return stamps, values, np.array([r.sequence for r in acc])


def test_packaged_dbc_matches_the_documented_layouts() -> None:
    c, f = classic(), fd_layout()
    assert (c.frame_id, c.length, c.is_extended, c.is_fd, c.slots) == (0x375, 8, False, False, 1)
    assert (c.time_tick_ns, c.time_wrap) == (10_000, 1 << 16)
    assert (f.frame_id, f.length, f.is_fd, f.slots, f.time_tick_ns, f.time_wrap) == (0x376, 64, True, 9, 1000, 1 << 32)
    # classic: x, y, z int16 then t_10us u16, all little-endian
    got = c.decode(struct.pack("<hhhH", -4081, 7, 4081, 65535))
    assert (got.time_raw, got.period_raw) == (65535, None)
    assert got.counts.tolist() == [[-4081, 7, 4081]]
    # FD: u32 t_us, u16 period_us, u8 n, then n x (x, y, z) int16; unused slots zero
    samples = [(i, -i, 1000 * i) for i in range(1, 5)]
    data = struct.pack("<IHB", 0xFFFFFFF0, 312, 4) + struct.pack("<12h", *sum(samples, ())) + bytes(64 - 7 - 24)
    got = f.decode(data)
    assert (got.time_raw, got.period_raw) == (0xFFFFFFF0, 312)
    assert got.counts.tolist() == [list(s) for s in samples]


def test_decode_is_the_dbc_through_cantools() -> None:
    """Our counts are cantools' physical values (g) over 49 mg, for every slot."""
    db = load_db(packaged_dbc())
    rng = np.random.default_rng(5)
    f = fd_layout()
    for _ in range(50):
        counts = rng.integers(-32768, 32768, size=(9, 3))
        data = f.encode(int(rng.integers(0, 1 << 32)), 312, counts)
        phys = cast(dict[str, float], db.decode_message(0x376, data))
        expect = np.array([[phys[f"{a}{i}"] for a in "xyz"] for i in range(9)]) / LSB_G
        np.testing.assert_allclose(f.decode(data).counts, expect, rtol=1e-12)
        assert np.array_equal(f.decode(data).counts, counts)  # and exactly the integers sent


def test_unknown_id_wrong_dlc_error_and_remote_frames_are_counted_and_kept_raw() -> None:
    lay = classic()
    p = TireCanProtocol(lay, wheel="fr")
    frames = [
        can.Message(arbitration_id=0x100, data=b"\x01\x02", is_extended_id=False),  # unknown id
        can.Message(arbitration_id=0x375, data=b"\x01\x02\x03", is_extended_id=True),  # same number, 29-bit
        msg(lay, b"\x01\x02\x03\x04\x05\x06"),  # wrong DLC
        msg(lay, b"", is_remote_frame=True, dlc=8),
        can.Message(arbitration_id=0x40 | 0x04, is_error_frame=True, data=bytes(8)),  # bus-off + controller
        msg(lay, lay.encode(100, None, np.array([[1, 2, 3]]))),  # the one good frame
    ]
    out: list[Record] = []
    for i, m in enumerate(frames):
        out += p.feed(m, T0 + i * 1000)
    out += p.flush(T0 + 10_000)
    s = p.stats()
    assert (s["unknown_id"], s["bad_dlc"], s["remote_frames"], s["error_frames"], s["bus_off"]) == (2, 1, 1, 1, 1)
    assert s["frames"] == 6 and s["samples"] == 1 and s["rejected"] == 2
    raw = [CanFrameCodec("tire_fr").decode(r.data) for r in out if r.topic == "/tire/fr/raw"]
    assert [r.sequence for r in out if r.topic == "/tire/fr/raw"] == list(range(6))
    assert [(f.arbitration_id, f.is_extended, f.dlc, f.data) for f in raw[:3]] == [
        (0x100, False, 2, b"\x01\x02"),
        (0x375, True, 3, b"\x01\x02\x03"),
        (0x375, False, 6, bytes(range(1, 7))),
    ]
    assert raw[3].is_rtr and raw[3].dlc == 8 and raw[4].is_error and raw[4].arbitration_id == 0x44
    _, values, _ = accel(out)
    np.testing.assert_allclose(values, [[LSB_G * G0, 2 * LSB_G * G0, 3 * LSB_G * G0]])


def test_fd_frame_with_impossible_sample_count_is_rejected_and_kept_raw() -> None:
    f = fd_layout()
    p = TireCanProtocol(f, wheel="fr", fd=True, rate=3200)
    data = struct.pack("<IHB", 1000, 312, 10) + bytes(57)
    out = p.feed(msg(f, data), T0)
    assert p.stats()["decode_errors"] == 1 and p.stats()["samples"] == 0
    assert CanFdFrameCodec("tire_fr").decode(out[0].data).data == data


def synthetic_fd(
    frames: int, lost: set[int], *, jitter_ns: int = 2_000_000, seed: int = 0
) -> tuple[list[tuple[can.Message, int]], np.ndarray]:
    """FD frames of 9 samples at 3200 Hz (device says period 312 µs; truly 312.5), some lost."""
    f = fd_layout()
    rng = np.random.default_rng(seed)
    period = 1e9 / 3200
    true = T0 + np.arange(frames * 9) * period
    counts = rng.integers(-4000, 4000, size=(frames * 9, 3))
    out = []
    for k in range(frames):
        if k in lost:
            continue
        t = true[k * 9 : k * 9 + 9]
        dev_us = int((t[0] - T0) // 1000) + (1 << 32) - 3_000_000  # the u32 µs counter wraps at ~3 s
        host = int(t[-1]) + LATENCY + int(rng.uniform(0, jitter_ns))
        out.append((msg(f, f.encode(dev_us, 312, counts[k * 9 : k * 9 + 9])), host))
    return out, np.column_stack([true, counts])


def test_loss_is_counted_exactly_at_3200hz_even_for_long_gaps() -> None:
    """The period field says 312 µs; counting a 1.2 s gap with it would be off by 20 samples."""
    lost = {200} | set(range(400, 440)) | set(range(900, 1330)) | {1500, 1501}
    batch, truth = synthetic_fd(2000, lost)
    p = TireCanProtocol(fd_layout(), wheel="fr", fd=True, rate=3200)
    out = p.feed_many(batch) + p.flush(batch[-1][1])
    stamps, values, seqs = accel(out)
    assert p.stats()["samples_lost"] == 9 * len(lost) and p.stats()["gaps"] == 4
    np.testing.assert_allclose(values, truth[seqs, 1:] * LSB_G * G0, rtol=1e-12)  # seq = true sample index
    err = stamps - truth[seqs, 0] - LATENCY
    assert np.abs(err).max() < 30_000  # lower envelope: the 2 ms jitter is gone
    assert abs(float(p.stats()["period_us"]) - 312.5) < 1e-3


def test_classic_u16_counter_wraps_and_a_gap_longer_than_the_wrap_is_counted() -> None:
    lay = classic()
    p = TireCanProtocol(lay, wheel="fr", rate=500)
    rng = np.random.default_rng(1)
    n = 2500  # 5 s: the 655.36 ms counter wraps 7 times
    lost = set(range(1000, 1500))  # 1 s without frames
    batch = []
    for i in range(n):
        if i in lost:
            continue
        t = T0 + i * 2_000_000
        ticks = (i * 200 + 40_000) % 65536
        data = lay.encode(ticks, None, np.array([[i % 100, -i % 50, 7]]))
        batch.append((msg(lay, data), t + LATENCY + int(rng.uniform(0, 1e6))))
    out = p.feed_many(batch) + p.flush(batch[-1][1])
    stamps, values, seqs = accel(out)
    assert p.stats()["samples_lost"] == 500 and p.stats()["resets"] == 0
    assert np.array_equal(seqs, np.array([i for i in range(n) if i not in lost]))
    np.testing.assert_allclose(values[:, 0], seqs % 100 * LSB_G * G0, rtol=1e-12)
    assert np.abs(stamps - (T0 + seqs * 2_000_000 + LATENCY)).max() < 30_000


def user_layout(message: str) -> CanTireLayout:
    if message == "WheelVib":
        sig = CanSignals("WheelVib", x="Acc_Rad", y="Acc_Tan", z="Acc_Lat", time="Stamp")
    else:
        sig = CanSignals(
            "WheelVibFd", x=["Ax_0", "Ax_1"], y=["Ay_0", "Ay_1"], z=["Az_0", "Az_1"], time="Time", period="Period"
        )
    return CanTireLayout.load(str(USER_DBC), sig, fd=message != "WheelVib")


def test_user_dbc_motorola_extended_id_mg_and_100us_ticks() -> None:
    """Other names, big-endian, 29-bit id, accel in mg (49 mg/LSB), time in 0.1 ms ticks."""
    db = load_db(USER_DBC)
    lay = user_layout("WheelVib")
    assert (lay.frame_id, lay.is_extended, lay.time_tick_ns, lay.time_wrap) == (0x18FF1234, True, 100_000, 1 << 16)
    p = TireCanProtocol(lay, wheel="rl", rate=500)
    rng = np.random.default_rng(2)
    mg = rng.integers(-4000, 4000, size=(600, 3)) * 49  # what the sensor measured, in mg
    batch = []
    for i, (rad, tan, lat) in enumerate(mg.tolist()):
        phys = {"Acc_Rad": rad, "Acc_Tan": tan, "Acc_Lat": lat, "Stamp": (i * 20 % 65536) / 10}
        data = db.encode_message("WheelVib", phys)
        m = can.Message(arbitration_id=0x18FF1234, is_extended_id=True, data=data)
        batch.append((m, T0 + i * 2_000_000 + LATENCY))
    out = p.feed_many(batch) + p.flush(T0 + 10**10)
    stamps, values, seqs = accel(out, "rl")
    assert len(values) == 600 and p.stats()["samples_lost"] == 0 and p.stats()["unknown_id"] == 0
    np.testing.assert_allclose(values, mg * 1e-3 * G0, rtol=1e-12)  # x = radial etc. as mapped
    assert np.abs(stamps - (T0 + seqs * 2_000_000 + LATENCY)).max() < 5_000


def test_user_dbc_fd_two_samples_offset_scaling_in_m_s2() -> None:
    """12-bit unsigned signals with a DBC offset, in m/s², two samples and a 10 µs period per frame."""
    db = load_db(USER_DBC)
    lay = user_layout("WheelVibFd")
    assert (lay.slots, lay.period_tick_ns, lay.is_fd) == (2, 10_000, True)
    p = TireCanProtocol(lay, wheel="fl", fd=True, rate=1000)
    rng = np.random.default_rng(3)
    ms2 = np.round(rng.uniform(-100, 100, size=(800, 3)) / 0.05) * 0.05  # on the DBC's 0.05 m/s² grid
    batch = []
    for k in range(400):
        s = ms2[2 * k : 2 * k + 2]
        sig = {f"A{a}_{i}": float(s[i, j]) for i in range(2) for j, a in enumerate("xyz")}
        data = db.encode_message("WheelVibFd", {**sig, "Time": k * 2000 + 17, "Period": 1000, "Status": 5})
        m = can.Message(arbitration_id=0x600, is_extended_id=False, is_fd=True, data=data)
        batch.append((m, T0 + k * 2_000_000 + 1_000_000 + LATENCY))
    out = p.feed_many(batch) + p.flush(T0 + 10**10)
    stamps, values, seqs = accel(out, "fl")
    assert len(values) == 800 and p.stats()["samples_lost"] == 0
    np.testing.assert_allclose(values, ms2, atol=1e-9)
    assert np.abs(stamps - (T0 + seqs * 1_000_000 + LATENCY)).max() < 5_000


@pytest.mark.parametrize(
    ("signals", "fd", "needle"),
    [
        (CanSignals("Nope", "a", "b", "c", "t"), False, "'Nope' is not in"),
        (CanSignals("WheelVib", "Acc_Rad", "Acc_Tan", "Acc_Lat", "Acc_Lat"), False, "unsigned integer counter"),
        (CanSignals("WheelVib", "Acc_Rad", ["Acc_Tan", "Acc_Lat"], "Acc_Lat", "Stamp"), False, "same number"),
        (CanSignals("WheelVib", "Acc_Rad", "Acc_Tan", "Missing", "Stamp"), False, "'Missing' is not in message"),
        (CanSignals("WheelVibFd", "Ax_0", "Ay_0", "Status", "Time"), True, "set signals.accel_unit"),
        (CanSignals("WheelVib", "Acc_Rad", "Acc_Tan", "Acc_Lat", "Stamp", time_tick_us=0), False, "whole number"),
    ],
)
def test_bad_signal_maps_name_the_problem(signals: CanSignals, fd: bool, needle: str) -> None:
    with pytest.raises(LayoutError, match=needle):
        CanTireLayout.load(str(USER_DBC), signals, fd=fd)


def test_user_dbc_needs_a_signal_map_and_a_readable_file(tmp_path: Path) -> None:
    with pytest.raises(LayoutError, match="needs 'signals'"):
        CanTireLayout.load(str(USER_DBC), None, fd=False)
    with pytest.raises(LayoutError, match="no such file"):
        CanTireLayout.load(str(tmp_path / "none.dbc"), CanSignals("A", "x", "y", "z", "t"), fd=False)
    (tmp_path / "bad.dbc").write_text("BO_ this is not a dbc\n SG_ ???")
    with pytest.raises(LayoutError, match="cannot be parsed"):
        CanTireLayout.load(str(tmp_path / "bad.dbc"), CanSignals("A", "x", "y", "z", "t"), fd=False)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from([0x375, 0x376, 0x100, 0x7FF]), st.binary(max_size=64), st.booleans()),
        max_size=30,
    )
)
def test_any_frames_are_logged_raw_and_never_crash(frames: list[tuple[int, bytes, bool]]) -> None:
    p = TireCanProtocol(fd_layout(), wheel="fr", fd=True, rate=3200)
    codec = CanFdFrameCodec("tire_fr")
    for i, (ident, data, err) in enumerate(frames):
        m = can.Message(arbitration_id=ident, is_extended_id=False, data=data, is_fd=len(data) > 8, is_error_frame=err)
        out = p.feed(m, T0 + i)
        raw = codec.decode(out[0].data)
        assert (raw.arbitration_id, raw.data, raw.is_error) == (ident, data, err)
    s = {k: v for k, v in p.stats().items() if isinstance(v, int)}
    assert s["frames"] == len(frames)
    assert s["unknown_id"] + s["bad_dlc"] + s["error_frames"] + s["frames_decoded"] + s["decode_errors"] == len(frames)


def test_a_corrupted_counter_is_no_reset_and_loss_is_still_counted_exactly() -> None:
    """Stress pass 26 (loaded): an slcan line spliced by lost bytes gave one frame a wild counter
    next to a run of lost frames at the u32 wrap. It was a reset and the next frame another, and a
    reset counts no loss, so every later sample was misnumbered. Now a lone jump is taken off the
    line: put back in place when it exactly fills the gap it left, else counted and left out."""
    f = fd_layout()
    lost = set(range(1062, 1066))  # just before the counter wraps (frame ~1066)
    batch, truth = synthetic_fd(2000, lost)
    kept = [k for k in range(2000) if k not in lost]

    def recount(k: int, time_raw: int) -> None:
        i = kept.index(k)
        m, host = batch[i]
        batch[i] = (msg(f, f.encode(time_raw, 312, f.decode(bytes(m.data)).counts)), host)

    recount(1066, 1_865_879_633)  # the wild counter of pass 26, right after the lost run
    recount(500, f.decode(bytes(batch[kept.index(500)][0].data)).time_raw + 50_000)  # 50 ms ahead
    recount(1500, f.decode(bytes(batch[kept.index(1500)][0].data)).time_raw - 1_000_000)  # 1 s behind
    p = TireCanProtocol(f, wheel="fr", fd=True, rate=3200)
    out = p.feed_many(batch) + p.flush(batch[-1][1])
    stamps, values, seqs = accel(out)
    s = p.stats()
    assert s["resets"] == 0, s
    assert s["repaired_frames"] == 2 and s["late_frames"] == 1 and s["rejected"] == 1  # 500, 1500; 1066
    assert s["samples_lost"] == 9 * (len(lost) + 1) and s["gaps"] == 1
    np.testing.assert_allclose(values, truth[seqs, 1:] * LSB_G * G0, rtol=1e-12)  # seq = true sample index
    assert set(seqs.tolist()) == {i for k in kept if k != 1066 for i in range(9 * k, 9 * k + 9)}
    assert np.abs(stamps - truth[seqs, 0] - LATENCY).max() < 30_000
