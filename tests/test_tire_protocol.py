"""TireSerialProtocol fed with bytes and host times (no port): counts, stamps, calibration."""

from __future__ import annotations

import numpy as np
import pytest

from sovkit.configtools import build
from sovkit.drivers.tire.adxl375 import G0, LSB_G
from sovkit.drivers.tire.frame import encode_frame_v1
from sovkit.drivers.tire.serial import TireSerialConfig, TireSerialProtocol
from sovkit.schemas.imu import ImuCodec
from sovkit.schemas.raw import RawChunkCodec

HOST0 = 1_700_000_000_000_000_000


def config(**kw: object) -> TireSerialConfig:
    return build(TireSerialConfig, {"kind": "tire-serial", "port": "loop://", "wheel": "fr", **kw})


def stream(
    n_frames: int,
    *,
    n: int = 10,
    period_us: int = 2000,
    t0_us: int = 0,
    drop: set[int] = frozenset(),
    reset_at: int | None = None,
    seed: int = 0,
):
    """(bytes, host_ns, true first-sample host ns, counts) per delivered frame."""
    rng = np.random.default_rng(seed)
    out = []
    seq, t_dev = 0, t0_us
    for k in range(n_frames):
        if reset_at is not None and k == reset_at:
            seq, t_dev = 0, 500
        counts = rng.integers(-4000, 4000, (n, 3)).astype(np.int16)
        true_first = HOST0 + k * n * period_us * 1000
        if k not in drop:
            host = true_first + (n - 1) * period_us * 1000 + int(rng.uniform(0, 3e6))
            out.append((encode_frame_v1(seq, t_dev, period_us, counts), host, true_first, counts))
        seq = (seq + 1) & 0xFFFF
        t_dev = (t_dev + n * period_us) & 0xFFFFFFFF
    return out


def run(proto: TireSerialProtocol, frames: list) -> list:
    records = []
    for data, host, _, _ in frames:
        records += proto.feed(data, host)
    records += proto.flush(frames[-1][1])
    return records


def accel(records: list) -> list:
    return [r for r in records if r.topic == "/tire/fr/accel"]


def test_every_sample_once_in_order_with_stamps_and_raw_bytes() -> None:
    proto = TireSerialProtocol(config(rate=500))
    frames = stream(300)
    records = run(proto, frames)
    acc = accel(records)
    assert len(acc) == 3000
    assert [r.sequence for r in acc] == list(range(3000))
    stamps, values = ImuCodec("tire_fr").decode([r.data for r in acc])
    true = np.concatenate([f[2] + np.arange(10) * 2_000_000 for f in frames])
    assert np.abs(stamps - true).max() < 500_000
    assert all(r.publish_time == s for r, s in zip(acc, stamps.tolist(), strict=True))
    counts = np.concatenate([f[3] for f in frames])
    np.testing.assert_allclose(values, counts * LSB_G * G0)
    raw = [r for r in records if r.topic == "/tire/fr/raw"]
    assert [RawChunkCodec("tire_fr").decode(r.data)[1] for r in raw] == [f[0] for f in frames]
    assert [r.log_time for r in raw] == [f[1] for f in frames]


def test_dropped_frames_are_counted_exactly_and_sequence_shows_the_gap() -> None:
    proto = TireSerialProtocol(config())
    frames = stream(200, drop={10, 11, 50, 199 - 1})
    acc = accel(run(proto, frames))
    s = proto.stats()
    assert s["samples_lost"] == 40 and s["frames_lost"] == 4 and s["gaps"] == 3
    seqs = [r.sequence for r in acc]
    assert seqs[100] - seqs[99] == 21  # 10*10 .. the jump over frames 10 and 11


def test_counter_wrap_is_not_a_gap_or_reset() -> None:
    proto = TireSerialProtocol(config())
    frames = stream(300, t0_us=(1 << 32) - 200_000)  # wraps after 10 frames
    acc = accel(run(proto, frames))
    s = proto.stats()
    assert s["samples_lost"] == 0 and s["resets"] == 0 and len(acc) == 3000
    stamps, _ = ImuCodec("tire_fr").decode([r.data for r in acc])
    assert np.all(np.diff(stamps) > 0)


def test_device_reset_is_counted_and_stamps_stay_right() -> None:
    proto = TireSerialProtocol(config())
    frames = stream(400, reset_at=200)
    acc = accel(run(proto, frames))
    s = proto.stats()
    assert s["resets"] == 1 and s["samples_lost"] == 0 and len(acc) == 4000
    stamps, _ = ImuCodec("tire_fr").decode([r.data for r in acc])
    true = np.concatenate([f[2] + np.arange(10) * 2_000_000 for f in frames])
    assert np.abs(stamps - true)[:1990].max() < 500_000
    assert np.abs(stamps - true)[2100:].max() < 500_000


def test_calibration_and_axis_mapping() -> None:
    cal = {"offset": [10, 0, -5], "scale": [1.0, 2.0, 0.5], "axes": ["+z", "-x", "+y"]}
    proto = TireSerialProtocol(config(calibration=cal, hold_seconds=0))
    counts = np.array([[110, 20, 45]], dtype=np.int16)
    recs = accel(proto.feed(encode_frame_v1(0, 0, 2000, counts), HOST0))
    _, values = ImuCodec("tire_fr").decode([recs[0].data])
    lsb = LSB_G * G0
    # radial <- +z: (45 - -5) * 0.5; tangential <- -x: -(110 - 10) * 1; lateral <- +y: 20 * 2
    np.testing.assert_allclose(values[0], [50 * 0.5 * lsb, -100 * lsb, 40 * lsb])


@pytest.mark.parametrize("axes", [["+x", "+x", "+z"], ["x", "y"], ["+q", "y", "z"]])
def test_bad_axis_mapping_is_a_config_error(axes: list[str]) -> None:
    from sovkit.errors import ConfigError

    with pytest.raises(ConfigError, match="calibration"):
        config(calibration={"axes": axes})


def test_garbage_and_crc_errors_reach_the_counters() -> None:
    proto = TireSerialProtocol(config())
    frames = stream(20)
    bad = bytearray(frames[5][0])
    bad[20] ^= 0xFF
    frames[5] = (bytes(bad), *frames[5][1:])
    frames[7] = (b"\x01\x02\x03" + frames[7][0], *frames[7][1:])
    acc = accel(run(proto, frames))
    s = proto.stats()
    assert s["crc_errors"] == 1 and s["samples_lost"] == 10 and s["garbage_bytes"] >= 3
    assert len(acc) == 190


def test_ascii_format_decodes_and_counts_bad_lines() -> None:
    proto = TireSerialProtocol(config(format="ascii", rate=500, hold_seconds=0))
    lines = b"".join(f"{i * 2000},{i},{-i},{2 * i}\n".encode() for i in range(100))
    recs = accel(proto.feed(lines + b"garbage\n", HOST0 + 200_000_000))
    assert len(recs) == 100 and proto.stats()["rejected"] == 1
    _, values = ImuCodec("tire_fr").decode([r.data for r in recs])
    np.testing.assert_allclose(values[7], np.array([7, -7, 14]) * LSB_G * G0)


def test_sample_sequences_wrap_at_32_bits_as_mcap_sequence_does() -> None:
    from sovkit.drivers.tire.stream import _sequences

    assert list(_sequences(7, 4)) == [7, 8, 9, 10]
    assert list(_sequences((1 << 32) - 2, 4)) == [(1 << 32) - 2, (1 << 32) - 1, 0, 1]
    assert list(_sequences((3 << 32) + 5, 3)) == [5, 6, 7]
    assert list(_sequences((1 << 32) - 3, 3)) == [(1 << 32) - 3, (1 << 32) - 2, (1 << 32) - 1]
