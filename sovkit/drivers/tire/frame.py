"""Sans-I/O parsers of the tire MCU's serial wire formats (see docs/protocols/tire-serial.md).

Bytes go in, :class:`TireFrame` objects come out; nothing here touches a port. Garbage is
skipped, CRC failures are counted and the parser resynchronises on the next sync word,
so any byte sequence is safe to feed.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

SYNC = b"\xa5\x5a"
VERSION = 1
HEADER = struct.Struct("<2sBBHIH")  # sync, version, n, seq, t_us, period_us
HEADER_SIZE = HEADER.size  # 12
MAX_SAMPLES = 64
MAX_BUFFER = 1 << 16
COUNTS = np.dtype("<i2")  # little-endian int16 on the wire
NATIVE = np.dtype(np.int16) == COUNTS  # a view of the frame's bytes is already the counts


def crc16_ccitt_false(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF, no reflection, no final xor)."""
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True, slots=True)
class TireFrame:
    """One decoded frame: ``n`` samples starting at device time ``t_us``."""

    seq: int | None  # None for formats without a frame counter (ascii)
    t_us: int  # device time of the first sample (u32, wraps)
    period_us: int  # 0 when unknown (ascii)
    counts: npt.NDArray[np.int16]  # [n, 3] raw counts, sensor axis order


def encode_frame_v1(seq: int, t_us: int, period_us: int, counts: npt.NDArray[np.int16]) -> bytes:
    """Build one frame-v1 frame (used by the fake device and tests)."""
    n = len(counts)
    if not 1 <= n <= MAX_SAMPLES:
        raise ValueError(f"a frame holds 1..{MAX_SAMPLES} samples, not {n}")
    body = HEADER.pack(SYNC, VERSION, n, seq & 0xFFFF, t_us & 0xFFFFFFFF, period_us)
    body += np.ascontiguousarray(counts, dtype="<i2").tobytes()
    return body + struct.pack("<H", crc16_ccitt_false(body[2:]))


class FrameV1Parser:
    """Split a byte stream into frame-v1 frames."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0
        self.bad_headers = 0
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[TireFrame]:
        """Push bytes; return the complete, CRC-valid frames they finish."""
        buf = self._buf
        buf += data
        out: list[TireFrame] = []
        pos = 0
        end = len(buf)
        while True:
            i = buf.find(SYNC, pos)
            if i < 0:
                keep = end - 1 if end > pos and buf[end - 1] == SYNC[0] else end
                self.garbage_bytes += keep - pos
                pos = keep
                break
            self.garbage_bytes += i - pos
            pos = i
            if end - pos < HEADER_SIZE:
                break
            _, version, n, seq, t_us, period = HEADER.unpack_from(buf, pos)
            if version != VERSION or not 1 <= n <= MAX_SAMPLES:
                self.bad_headers += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            total = HEADER_SIZE + 6 * n + 2
            if end - pos < total:
                break
            crc_at = pos + total - 2
            (crc,) = struct.unpack_from("<H", buf, crc_at)
            frame = buf[pos:crc_at]  # a copy of its own: the counts below are a view of it
            if crc != crc16_ccitt_false(memoryview(frame)[2:]):
                self.crc_errors += 1
                self.garbage_bytes += 1
                pos += 1
                continue
            counts = np.frombuffer(frame, dtype=COUNTS, offset=HEADER_SIZE).reshape(n, 3)
            out.append(TireFrame(seq, t_us, period, counts if NATIVE else counts.astype(np.int16)))
            self.frames += 1
            pos += total
        del buf[:pos]
        if len(buf) > MAX_BUFFER:  # cannot happen with valid lengths; bound memory anyway
            self.garbage_bytes += len(buf)
            buf.clear()
        return out


class AsciiParser:
    """Lines ``t_us,x,y,z`` (decimal raw counts); a malformed line is counted and skipped."""

    MAX_LINE = 256

    def __init__(self) -> None:
        self._buf = bytearray()
        self.frames = 0
        self.crc_errors = 0  # no checksum in this format; kept for uniform counters
        self.bad_lines = 0
        self.garbage_bytes = 0

    def feed(self, data: bytes) -> list[TireFrame]:
        """Push bytes; return one single-sample frame per valid line."""
        self._buf += data
        *lines, rest = self._buf.split(b"\n")
        if len(rest) > self.MAX_LINE:
            self.bad_lines += 1
            self.garbage_bytes += len(rest)
            rest = bytearray()
        self._buf = bytearray(rest)
        out = []
        for raw in lines:
            line = raw.strip()
            if not line:
                continue
            try:
                t_us, x, y, z = (int(v) for v in line.split(b","))
            except ValueError:
                self.bad_lines += 1
                self.garbage_bytes += len(line)
                continue
            if not (0 <= t_us <= 0xFFFFFFFF and all(-32768 <= v <= 32767 for v in (x, y, z))):
                self.bad_lines += 1
                continue
            out.append(TireFrame(None, t_us, 0, np.array([[x, y, z]], dtype=np.int16)))
            self.frames += 1
        return out
