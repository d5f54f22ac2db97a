"""frame-v1 and ascii parsers: framing, CRC, resync, arbitrary bytes."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from sovkit.drivers.tire.frame import (
    AsciiParser,
    FrameV1Parser,
    crc16_ccitt_false,
    encode_frame_v1,
)


def frames(count: int, n: int = 5, seed: int = 0) -> list[tuple[int, int, np.ndarray, bytes]]:
    rng = np.random.default_rng(seed)
    out = []
    for k in range(count):
        counts = rng.integers(-4000, 4000, (n, 3)).astype(np.int16)
        out.append((k, 1000 + k * n * 2000, counts, encode_frame_v1(k, 1000 + k * n * 2000, 2000, counts)))
    return out


def test_crc_matches_the_ccitt_false_check_value() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1  # catalogue check value


def test_layout_matches_the_documented_wire_format() -> None:
    counts = np.array([[1, -2, 3]], dtype=np.int16)
    data = encode_frame_v1(0x1234, 0xA1B2C3D4, 312, counts)
    assert data[:2] == b"\xa5\x5a" and data[2] == 1 and data[3] == 1
    assert data[4:6] == b"\x34\x12" and data[6:10] == b"\xd4\xc3\xb2\xa1" and data[10:12] == (312).to_bytes(2, "little")
    assert data[12:18] == b"\x01\x00\xfe\xff\x03\x00"
    assert int.from_bytes(data[18:20], "little") == crc16_ccitt_false(data[2:18])


def test_roundtrip_across_arbitrary_read_boundaries() -> None:
    sent = frames(50)
    stream = b"".join(f[3] for f in sent)
    parser = FrameV1Parser()
    got = []
    rng = np.random.default_rng(3)
    pos = 0
    while pos < len(stream):
        step = int(rng.integers(1, 40))
        got += parser.feed(stream[pos : pos + step])
        pos += step
    assert [f.seq for f in got] == list(range(50))
    for f, (_, t_us, counts, _) in zip(got, sent, strict=True):
        assert f.t_us == t_us and f.period_us == 2000
        np.testing.assert_array_equal(f.counts, counts)
    assert parser.crc_errors == 0 and parser.garbage_bytes == 0


def test_garbage_between_frames_is_skipped_and_counted() -> None:
    sent = frames(10)
    junk = [b"\x00\xff\x13", b"\xa5", b"\xa5\x5a\x07", b"hello world", b"\xa5\x5a\x01\x00"]
    stream = b"".join(junk[i % len(junk)] + f[3] for i, f in enumerate(sent))
    parser = FrameV1Parser()
    got = parser.feed(stream)
    assert [f.seq for f in got] == list(range(10))
    assert parser.garbage_bytes == sum(len(junk[i % len(junk)]) for i in range(10))


def test_crc_corrupted_frame_is_rejected_and_neighbours_kept() -> None:
    sent = frames(5)
    bad = bytearray(sent[2][3])
    bad[15] ^= 0x01
    parser = FrameV1Parser()
    got = parser.feed(sent[0][3] + sent[1][3] + bytes(bad) + sent[3][3] + sent[4][3])
    assert [f.seq for f in got] == [0, 1, 3, 4]
    assert parser.crc_errors == 1


def test_corrupted_length_field_does_not_swallow_the_next_frame() -> None:
    sent = frames(3)
    bad = bytearray(sent[1][3])
    bad[3] = 64  # claims 64 samples: the parser waits for 398 bytes, then the CRC fails
    later = [f[3] for f in frames(20)[3:]]
    parser = FrameV1Parser()
    got = parser.feed(sent[0][3] + bytes(bad) + sent[2][3])
    assert [f.seq for f in got] == [0]  # still waiting for the claimed length
    got += parser.feed(b"".join(later))
    assert [f.seq for f in got] == [0, 2, *range(3, 20)]
    assert parser.crc_errors == 1


@settings(max_examples=300, deadline=None)
@given(st.lists(st.binary(max_size=300), max_size=20))
def test_arbitrary_bytes_never_crash_the_parser(chunks: list[bytes]) -> None:
    parser = FrameV1Parser()
    good = frames(1)[0][3]
    for chunk in chunks:
        for f in parser.feed(chunk):
            assert 1 <= len(f.counts) <= 64
    # and after any garbage, a valid frame (after a sync-free gap) still comes through
    got = parser.feed(b"\x00" * 400 + good)
    assert got and got[-1].seq == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=500))
def test_arbitrary_bytes_never_crash_the_ascii_parser(data: bytes) -> None:
    parser = AsciiParser()
    for f in parser.feed(data):
        assert f.counts.shape == (1, 3)
    assert parser.feed(b"\n12,1,2,3\n")[-1].t_us == 12


def test_ascii_lines_and_bad_lines() -> None:
    parser = AsciiParser()
    got = parser.feed(b"100,1,-2,3\n200,4,5\nabc\n300,7,8,9\r\n40")
    assert [f.t_us for f in got] == [100, 300]
    assert parser.bad_lines == 2
    assert parser.feed(b"0,1,1,1\n")[0].t_us == 400
