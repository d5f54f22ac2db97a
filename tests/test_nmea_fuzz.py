"""Hypothesis: arbitrary bytes into the NMEA protocol object, and codecs against the generic encoder."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sovkit.drivers.gnss.messages import SentenceCodec
from sovkit.drivers.gnss.nmea import NmeaProtocol
from sovkit.record import Record
from sovkit.schemas.registry import encoder, header
from tests.gnss_helpers import T0, bursts, config, decoded, epochs

VALID_STREAM = b"".join(d for d, _ in bursts(epochs(4)))
NMEA_ALPHABET = st.sampled_from([b"$", b"*", b",", b"\r\n", b"\n", b"GPGGA", b"GNRMC", b"A", b"0", b"12", b"\xd3"])
NMEAISH = st.lists(NMEA_ALPHABET, max_size=40).map(b"".join)


def _feed_all(proto: NmeaProtocol, chunks: list[bytes], step_ns: int) -> list[Record]:
    out: list[Record] = []
    for i, c in enumerate(chunks):
        out += proto.feed(c, T0 + i * step_ns)
        out += proto.poll(T0 + i * step_ns)
    out += proto.flush(T0 + len(chunks) * step_ns + 1)
    return out


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    chunks=st.lists(st.one_of(st.binary(max_size=200), NMEAISH), max_size=30),
    step_ns=st.sampled_from([0, 1_000_000, 700_000_000, 3_000_000_000]),
)
def test_arbitrary_bytes_never_raise_and_every_byte_is_accounted_for(chunks: list[bytes], step_ns: int) -> None:
    proto = NmeaProtocol(config(epoch_timeout_s=1.0))
    records = _feed_all(proto, chunks, step_ns)
    topics = {s.topic for s in proto.describe()}
    assert {r.topic for r in records} <= topics
    f = proto.framer
    assert f.pending == 0  # flushed
    stats = proto.stats()
    assert stats["sentences"] == sum(1 for r in records if r.topic == "/gnss/nmea")
    assert stats["sentences"] == int(stats["crc_errors"]) + int(stats["rejected"]) + proto.verdicts["valid"]
    assert f.bytes_in == sum(len(c) for c in chunks)
    # every byte is a line end, garbage (outside or inside a non-sentence '$...'), or part of a sentence
    assert f.bytes_in == f.line_end_bytes + int(stats["garbage_bytes"]) + proto.sentence_bytes
    for fix in decoded(records).get("/gnss/fix", []):
        assert fix.status.status == -1 or (math.isfinite(fix.latitude) and -90 <= fix.latitude <= 90)


@settings(max_examples=150, deadline=None)
@given(
    cuts=st.lists(st.integers(0, len(VALID_STREAM)), max_size=25),
    junk=st.lists(st.binary(max_size=30).map(lambda b: b.replace(b"$", b"")), max_size=25),
)
def test_valid_sentences_survive_any_split_and_garbage_without_dollar(cuts: list[int], junk: list[bytes]) -> None:
    """Garbage inserted between sentences (at line ends) never costs a fix."""
    lines = VALID_STREAM.splitlines(keepends=True)
    mixed = b"".join(ln + (junk[i] if i < len(junk) else b"") for i, ln in enumerate(lines))
    points = sorted(set(cuts))
    pieces = [mixed[a:b] for a, b in zip([0, *points], [*points, len(mixed)], strict=True)]
    proto = NmeaProtocol(config())
    out = decoded(_feed_all(proto, [p for p in pieces if p], 0))
    assert len(out["/gnss/fix"]) == 4
    assert [q.utc_ns for q in out["/gnss/quality"]] == [e.utc_ns for e in epochs(4)]
    assert proto.stats()["crc_errors"] == 0 and proto.verdicts["valid"] == len(lines)


@settings(max_examples=200, deadline=None)
@given(
    frame_id=st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E), min_size=1, max_size=24),
    text=st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=120),
    stamp=st.integers(0, (2**31 - 1) * 1_000_000_000),  # builtin_interfaces/Time: int32 seconds
)
def test_sentence_codec_is_byte_identical_to_the_generic_encoder(frame_id: str, text: str, stamp: int) -> None:
    codec = SentenceCodec(frame_id)
    data = codec.encode(stamp, text)
    assert data == encoder("nmea_msgs/msg/Sentence")({"header": header(stamp, frame_id), "sentence": text})
    assert codec.decode(data) == (stamp, text)


FIELD = st.one_of(
    st.sampled_from(
        [
            "",
            "0",
            "4",
            "99999999999",
            "-3",
            "1e400",
            "nan",
            "123519",
            "235960",
            "4807.038",
            "N",
            "W",
            "A",
            "V",
            "RRN",
            "120394",
            "1.5",
            "00",
            "2026",
        ]
    ),
    st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E, exclude_characters="$*,"), max_size=12),
)


@settings(max_examples=250, deadline=None)
@given(
    sentences=st.lists(
        st.tuples(
            st.sampled_from(["GP", "GN", "GL", "BD", "P", "GY"]),
            st.sampled_from(["GGA", "RMC", "VTG", "GST", "ZDA", "GSA", "GNS", "GLL", "GSV", "TXT"]),
            st.lists(FIELD, max_size=20),
        ),
        min_size=1,
        max_size=12,
    ),
    step_ns=st.sampled_from([0, 50_000_000]),
)
def test_valid_checksums_around_any_field_contents_never_raise(
    sentences: list[tuple[str, str, list[str]]], step_ns: int
) -> None:
    """Checksum-valid sentences with nonsense fields: decoded or rejected, never an exception."""
    chunks = []
    for talker, kind, fields in sentences:
        body = ",".join([talker + kind, *fields]).encode()
        checksum = 0
        for b in body:
            checksum ^= b
        chunks.append(b"$" + body + b"*%02X\r\n" % checksum)
    proto = NmeaProtocol(config(hold_seconds=0.5))
    records = _feed_all(proto, chunks, step_ns)
    assert proto.stats()["crc_errors"] == 0
    assert proto.stats()["sentences"] == len(chunks)
    for topic, msgs in decoded(records).items():
        assert topic in {s.topic for s in proto.describe()} and msgs


@settings(max_examples=300, deadline=None)
@given(
    frame_id=st.text(st.characters(min_codepoint=0x21, max_codepoint=0x7E), min_size=1, max_size=12),
    stamp=st.integers(0, (2**31 - 1) * 1_000_000_000),
    numbers=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=32), min_size=48, max_size=48),
    ints=st.lists(st.integers(0, 255), min_size=6, max_size=6),
    utc=st.integers(-(2**63), 2**63 - 1),
    texts=st.lists(st.text(st.characters(min_codepoint=0x20, max_codepoint=0x7E), max_size=9), min_size=5, max_size=5),
)
def test_precompiled_fix_velocity_quality_codecs_are_byte_identical(
    *, frame_id: str, stamp: int, numbers: list[float], ints: list[int], utc: int, texts: list[str]
) -> None:
    from sovkit.drivers.gnss.messages import (
        FIX_SCHEMA,
        QUALITY_SCHEMA,
        VELOCITY_SCHEMA,
        encode_fix,
        encode_quality,
        encode_velocity,
    )

    h = header(stamp, frame_id)
    fix = {
        "header": h,
        "status": {"status": ints[0] - 128, "service": ints[1] * 255},
        "latitude": numbers[0],
        "longitude": numbers[1],
        "altitude": numbers[2],
        "position_covariance": numbers[3:12],
        "position_covariance_type": ints[2],
    }
    assert encode_fix(fix) == encoder(FIX_SCHEMA)(fix)
    vel = {
        "header": h,
        "twist": {
            "twist": {
                "linear": dict(zip("xyz", numbers[12:15], strict=True)),
                "angular": dict(zip("xyz", numbers[15:18], strict=True)),
            },
            "covariance": numbers[:36],
        },
    }
    assert encode_velocity(vel) == encoder(VELOCITY_SCHEMA)(vel)
    keys = [
        "hdop",
        "pdop",
        "vdop",
        "age_of_corrections_s",
        "altitude_msl_m",
        "geoid_separation_m",
        "std_lat_m",
        "std_lon_m",
        "std_alt_m",
        "speed_mps",
        "course_deg",
    ]
    q = {
        "header": h,
        "quality": ints[3],
        "quality_source": texts[0],
        "utc_ns": utc,
        "date_source": texts[1],
        "satellites": ints[4] * 250,
        "fix_mode": ints[5],
        "station_id": texts[2],
        "mode_indicator": texts[3],
        "talkers": texts[4],
        "sentences": ints[0],
        "epochs_missed": ints[1],
    }
    q.update(zip(keys, numbers[20:], strict=False))
    assert encode_quality(q) == encoder(QUALITY_SCHEMA)(q)
