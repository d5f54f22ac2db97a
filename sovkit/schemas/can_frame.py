"""Precompiled CDR codecs for raw CAN frames: ``can_msgs/msg/Frame`` and ``sov_msgs/msg/CanFdFrame``.

Both are fixed layouts for a fixed ``frame_id``, so one ``struct`` pack per frame replaces
the generic serializer; tests prove the bytes identical to mcap-ros2-support's.
``can_msgs/msg/Frame`` carries 8 data bytes at most, so buses opened in CAN FD mode log
``sov_msgs/msg/CanFdFrame`` (same leading fields, variable ``data`` up to 64 bytes).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

FRAME_SCHEMA = "can_msgs/msg/Frame"
FD_FRAME_SCHEMA = "sov_msgs/msg/CanFdFrame"
CDR_LE = b"\x00\x01\x00\x00"


@dataclass(frozen=True, slots=True)
class RawFrame:
    """A decoded raw frame (what a codec's ``decode`` returns)."""

    stamp_ns: int
    arbitration_id: int
    is_rtr: bool
    is_extended: bool
    is_error: bool
    dlc: int
    data: bytes
    is_fd: bool = False
    brs: bool = False
    esi: bool = False


def _header(frame_id: str) -> tuple[bytes, int]:
    fid = frame_id.encode() + b"\0"
    return fid, (-(12 + len(fid))) % 4  # padding before the uint32 id


class CanFrameCodec:
    """``can_msgs/msg/Frame``; a frame with more than 8 data bytes keeps its first 8 and its true dlc."""

    schema = FRAME_SCHEMA

    def __init__(self, frame_id: str) -> None:
        fid, pad = _header(frame_id)
        self._fid = fid
        self._struct = struct.Struct(f"<4siII{len(fid)}s{pad}xI???B8s")

    def encode(
        self,
        stamp_ns: int,
        arbitration_id: int,
        data: bytes,
        *,
        dlc: int | None = None,
        is_rtr: bool = False,
        is_extended: bool = False,
        is_error: bool = False,
        is_fd: bool = False,  # unused: same signature as CanFdFrameCodec.encode
        brs: bool = False,
        esi: bool = False,
    ) -> bytes:
        """One message; ``data`` is zero-padded (or cut) to the 8 bytes of the type."""
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        n = len(data) if dlc is None else dlc
        return self._struct.pack(
            CDR_LE,
            sec,
            nsec,
            len(self._fid),
            self._fid,
            arbitration_id,
            is_rtr,
            is_extended,
            is_error,
            min(n, 255),
            bytes(data[:8]),
        )

    def decode(self, message: bytes) -> RawFrame:
        """Fields of one message of this layout."""
        _, sec, nsec, _, _, can_id, rtr, ext, err, dlc, data = self._struct.unpack_from(message)
        payload = b"" if rtr else data[: min(dlc, 8)]  # a remote frame has a dlc but no data
        return RawFrame(sec * 1_000_000_000 + nsec, can_id, rtr, ext, err, dlc, payload)


class CanFdFrameCodec:
    """``sov_msgs/msg/CanFdFrame``: classic and FD frames with their full payload."""

    schema = FD_FRAME_SCHEMA

    def __init__(self, frame_id: str) -> None:
        fid, pad = _header(frame_id)
        self._fid = fid
        body = 12 + len(fid) + pad + 4 + 7  # ... id, 7 one-byte fields
        self._struct = struct.Struct(f"<4siII{len(fid)}s{pad}xI???B???{(-body) % 4}xI")

    def encode(
        self,
        stamp_ns: int,
        arbitration_id: int,
        data: bytes,
        *,
        dlc: int | None = None,
        is_rtr: bool = False,
        is_extended: bool = False,
        is_error: bool = False,
        is_fd: bool = False,
        brs: bool = False,
        esi: bool = False,
    ) -> bytes:
        """One message holding all of ``data``."""
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        n = len(data) if dlc is None else dlc
        head = self._struct.pack(
            CDR_LE,
            sec,
            nsec,
            len(self._fid),
            self._fid,
            arbitration_id,
            is_rtr,
            is_extended,
            is_error,
            min(n, 255),
            is_fd,
            brs,
            esi,
            len(data),
        )
        return head + bytes(data)

    def decode(self, message: bytes) -> RawFrame:
        """Fields of one message of this layout."""
        _, sec, nsec, _, _, can_id, rtr, ext, err, dlc, fd, brs, esi, n = self._struct.unpack_from(message)
        size = self._struct.size
        return RawFrame(
            sec * 1_000_000_000 + nsec, can_id, rtr, ext, err, dlc, bytes(message[size : size + n]), fd, brs, esi
        )


def frame_codec(frame_id: str, *, fd: bool) -> CanFrameCodec | CanFdFrameCodec:
    """The raw codec of a bus: ``CanFdFrame`` when it is opened in FD mode, ``Frame`` otherwise."""
    return CanFdFrameCodec(frame_id) if fd else CanFrameCodec(frame_id)
