"""Precompiled CDR encoder for ``sov_msgs/msg/RawChunk`` (bytes exactly as read)."""

from __future__ import annotations

import struct

SCHEMA = "sov_msgs/msg/RawChunk"


_STAMP = struct.Struct("<4siII")  # CDR header, sec, nanosec, frame_id length


def decode_chunk(message: bytes) -> tuple[int, bytes]:
    """(stamp ns, data) of a RawChunk message with any ``frame_id`` (read from the message itself)."""
    _, sec, nsec, fid_len = _STAMP.unpack_from(message)
    body = 12 + fid_len
    at = _STAMP.size + fid_len + (-body) % 4
    (n,) = struct.unpack_from("<I", message, at)
    return sec * 1_000_000_000 + nsec, message[at + 4 : at + 4 + n]


class RawChunkCodec:
    """Encode/decode raw link chunks with a fixed ``frame_id``; byte-identical to the generic encoder."""

    def __init__(self, frame_id: str) -> None:
        fid = frame_id.encode() + b"\0"
        body = 12 + len(fid)  # sec, nanosec, strlen, text (CDR body offsets)
        self._pad = (-body) % 4
        self._head = struct.Struct(f"<4siII{len(fid)}s{self._pad}xI")
        self._fid = fid

    def encode(self, stamp_ns: int, data: bytes) -> bytes:
        """One message holding ``data`` stamped ``stamp_ns``."""
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return self._head.pack(b"\x00\x01\x00\x00", sec, nsec, len(self._fid), self._fid, len(data)) + data

    def decode(self, message: bytes) -> tuple[int, bytes]:
        """(stamp ns, data) of one message."""
        _, sec, nsec, _, _, n = self._head.unpack_from(message)
        return sec * 1_000_000_000 + nsec, message[self._head.size : self._head.size + n]
