"""Raw CAN frame codecs: byte-identical to the generic CDR encoder, and real vendor logs kept raw."""

from __future__ import annotations

from pathlib import Path

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sovkit.drivers.tire.can_protocol import CanTireLayout, TireCanProtocol
from sovkit.schemas.can_frame import FD_FRAME_SCHEMA, FRAME_SCHEMA, CanFdFrameCodec, CanFrameCodec
from sovkit.schemas.registry import decoder, encoder, header

DATA = Path(__file__).parent / "data" / "can"
frame_ids = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_0123456789", min_size=0, max_size=13)
stamps = st.integers(min_value=0, max_value=(1 << 31) * 1_000_000_000 - 1)


@settings(max_examples=200, deadline=None)
@given(frame_ids, stamps, st.integers(0, (1 << 29) - 1), st.binary(max_size=8), st.tuples(*[st.booleans()] * 3))
def test_frame_codec_is_byte_identical_to_the_generic_encoder(
    fid: str, stamp: int, ident: int, data: bytes, flags: tuple[bool, bool, bool]
) -> None:
    rtr, ext, err = flags
    ours = CanFrameCodec(fid).encode(stamp, ident, data, is_rtr=rtr, is_extended=ext, is_error=err)
    generic = encoder(FRAME_SCHEMA)(
        {
            "header": header(stamp, fid),
            "id": ident,
            "is_rtr": rtr,
            "is_extended": ext,
            "is_error": err,
            "dlc": len(data),
            "data": list(data.ljust(8, b"\0")),
        }
    )
    assert ours == generic
    back = CanFrameCodec(fid).decode(ours)
    assert (back.stamp_ns, back.arbitration_id, back.is_extended, back.dlc) == (stamp, ident, ext, len(data))
    assert back.data == (b"" if rtr else data)


@settings(max_examples=200, deadline=None)
@given(frame_ids, stamps, st.integers(0, (1 << 29) - 1), st.binary(max_size=64), st.tuples(*[st.booleans()] * 2))
def test_fd_frame_codec_is_byte_identical_to_the_generic_encoder(
    fid: str, stamp: int, ident: int, data: bytes, flags: tuple[bool, bool]
) -> None:
    fd, brs = flags
    ours = CanFdFrameCodec(fid).encode(stamp, ident, data, is_fd=fd, brs=brs, esi=not brs)
    generic = encoder(FD_FRAME_SCHEMA)(
        {
            "header": header(stamp, fid),
            "id": ident,
            "is_rtr": False,
            "is_extended": False,
            "is_error": False,
            "dlc": len(data),
            "is_fd": fd,
            "brs": brs,
            "esi": not brs,
            "data": data,
        }
    )
    assert ours == generic
    back = CanFdFrameCodec(fid).decode(ours)
    assert (back.stamp_ns, back.data, back.is_fd, back.brs, back.esi) == (stamp, data, fd, brs, not brs)
    generic_back = decoder(FD_FRAME_SCHEMA)(ours)
    assert bytes(generic_back.data) == data and generic_back.dlc == len(data)


def test_an_fd_frame_on_a_classic_topic_keeps_its_true_length() -> None:
    raw = CanFrameCodec("tire_fr").decode(CanFrameCodec("tire_fr").encode(5, 0x376, bytes(range(64))))
    assert raw.dlc == 64 and raw.data == bytes(range(8))


LOGS = ["logfile.asc", "logfile_errorframes.asc", "test_CanFdMessage64.asc", "issue_1256.asc"]


@pytest.mark.parametrize("name", LOGS)
@pytest.mark.parametrize("fd", [False, True])
def test_real_vendor_logs_are_counted_and_kept_raw(name: str, fd: bool) -> None:
    """Frames from CANoe logs (error, remote, extended, FD-64, a real bus) are not tire frames:
    each one is counted once and comes back raw, byte for byte (FD topic) or its first 8 bytes."""
    frames = list(can.ASCReader(str(DATA / name)))
    p = TireCanProtocol(CanTireLayout.load(None, None, fd=fd), wheel="fr", fd=fd, rate=3200 if fd else 500)
    codec = CanFdFrameCodec("tire_fr") if fd else CanFrameCodec("tire_fr")
    for i, m in enumerate(frames):
        out = p.feed(m, 1_700_000_000_000_000_000 + i)
        assert len(out) == 1 and out[0].sequence == i
        raw = codec.decode(out[0].data)
        assert raw.arbitration_id == m.arbitration_id and raw.is_error == m.is_error_frame
        assert (raw.is_rtr, raw.is_extended, raw.dlc) == (m.is_remote_frame, m.is_extended_id, m.dlc)
        assert raw.data == (bytes(m.data) if fd or m.is_remote_frame else bytes(m.data)[:8])
        if fd:
            assert (raw.is_fd, raw.brs) == (m.is_fd, m.bitrate_switch)
    s = {k: v for k, v in p.stats().items() if isinstance(v, int)}
    errors = sum(m.is_error_frame for m in frames)
    assert s["frames"] == len(frames) and s["error_frames"] == errors and s["samples"] == 0
    assert s["unknown_id"] + s["error_frames"] == len(frames)
    assert s["truncated_raw"] == (0 if fd else sum(len(m.data) > 8 for m in frames))
