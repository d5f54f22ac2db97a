"""Fixed-layout CDR encoders for the camera topics (byte-identical to the generic encoder).

A ``CompressedImage`` with a fixed ``frame_id`` and ``format`` is a constant header, the
stamp, the JPEG length and the JPEG bytes: one ``struct.pack`` and one concatenation, so a
frame is copied once. A ``CameraInfo`` of a fixed calibration differs between frames only
in its stamp, so it is encoded once and the stamp is patched in.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Any

from sovkit.schemas.registry import decoder, encoder, header

IMAGE_SCHEMA = "sensor_msgs/msg/CompressedImage"
INFO_SCHEMA = "sensor_msgs/msg/CameraInfo"
EXPOSURE_SCHEMA = "sov_msgs/msg/CameraExposure"
CDR_LE = b"\x00\x01\x00\x00"  # encapsulation: CDR, little-endian
_STAMP = struct.Struct("<iI")


def _cdr_string(text: str, offset: int) -> tuple[bytes, int]:
    """A CDR string starting at body ``offset`` (4-aligned): length, text, NUL, pad to 4."""
    raw = text.encode() + b"\0"
    body = struct.pack("<I", len(raw)) + raw
    pad = (-(offset + len(body))) % 4
    return body + b"\0" * pad, offset + len(body) + pad


class CompressedImageCodec:
    """Encode/decode ``sensor_msgs/msg/CompressedImage`` for one ``frame_id`` and format."""

    def __init__(self, frame_id: str, fmt: str = "jpeg") -> None:
        self.frame_id = frame_id
        self.format = fmt
        fid, offset = _cdr_string(frame_id, 8)  # after sec, nanosec
        form, offset = _cdr_string(fmt, offset)
        self._middle = fid + form  # between the stamp and the data length
        self._data_at = 4 + 8 + len(self._middle) + 4  # encap + stamp + middle + length

    def encode(self, stamp_ns: int, data: bytes) -> bytes:
        """One message holding ``data`` (the JPEG as the camera produced it)."""
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return b"".join((CDR_LE, _STAMP.pack(sec, nsec), self._middle, struct.pack("<I", len(data)), data))

    def decode(self, message: bytes) -> tuple[int, bytes]:
        """(stamp ns, data) of a message of this layout."""
        sec, nsec = _STAMP.unpack_from(message, 4)
        (n,) = struct.unpack_from("<I", message, self._data_at - 4)
        return sec * 1_000_000_000 + nsec, message[self._data_at : self._data_at + n]


def decode_image(message: bytes) -> tuple[int, str, str, bytes]:
    """(stamp ns, frame_id, format, data) of any CompressedImage (generic, slow)."""
    msg = decoder(IMAGE_SCHEMA)(message)
    stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
    return stamp, msg.header.frame_id, msg.format, bytes(msg.data)


class StampedTemplateCodec:
    """A message whose only varying field is its header stamp: encode once, patch the stamp."""

    def __init__(self, schema: str, message: Mapping[str, Any]) -> None:
        self.schema = schema
        body = dict(message)
        body["header"] = header(0, str(message["header"]["frame_id"]))
        self._template = encoder(schema)(body)
        self._tail = self._template[12:]

    def encode(self, stamp_ns: int) -> bytes:
        """The message stamped ``stamp_ns``."""
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        return CDR_LE + _STAMP.pack(sec, nsec) + self._tail


def exposure_message(
    stamp_ns: int,
    frame_id: str,
    *,
    exposure_us: float = float("nan"),
    gain: float = float("nan"),
    gain_unit: str = "",
    white_balance_k: float = float("nan"),
    lens_position: int = -1,
) -> bytes:
    """A ``sov_msgs/msg/CameraExposure`` (30 Hz at most: the generic encoder is fast enough)."""
    return encoder(EXPOSURE_SCHEMA)(
        {
            "header": header(stamp_ns, frame_id),
            "exposure_us": float(exposure_us),
            "gain": float(gain),
            "gain_unit": gain_unit,
            "white_balance_k": float(white_balance_k),
            "lens_position": int(lens_position),
        }
    )
