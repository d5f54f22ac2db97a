"""Hypothesis: arbitrary bytes into the NMEA protocol object, and codecs against the generic encoder."""

from __future__ import annotations

import math

from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sovkit.drivers.gnss_messages import SentenceCodec
from sovkit.drivers.nmea_protocol import NmeaProtocol
from sovkit.schemas.registry import encoder, header
from tests.gnss_helpers import T0, bursts, config, decoded, epochs

VALID_STREAM = b"".join(d for d, _ in bursts(epochs(4)))
NMEA_ALPHABET = st.sampled_from([b"$", b"*", b",", b"\r\n", b"\n", b"GPGGA", b"GNRMC", b"A", b"0", b"12", b"\xd3"])
NMEAISH = st.lists(NMEA_ALPHABET, max_size=40).map(b"".join)


def _feed_all(proto: NmeaProtocol, chunks: list[bytes], step_ns: int) -> list:
    out = []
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
    assert stats["sentences"] == stats["crc_errors"] + stats["rejected"] + proto.verdicts["valid"]
    assert f.bytes_in == sum(len(c) for c in chunks)
    # every byte is a line end, garbage (outside or inside a non-sentence '$...'), or part of a sentence
    assert f.bytes_in == f.line_end_bytes + stats["garbage_bytes"] + proto.sentence_bytes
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
