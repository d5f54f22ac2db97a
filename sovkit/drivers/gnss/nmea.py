"""Sans-I/O NMEA 0183: bytes in, ``/gnss/*`` records out, on top of pynmeagps.

Framing (``$`` .. CR/LF) is done here; checksums are computed and sentences decoded with
pynmeagps. Every sentence candidate is logged to ``/gnss/nmea`` with its verdict in the
frame id (``gnss``, ``gnss_bad_checksum``, ``gnss_malformed``); only valid ones reach the
epoch merge. Bytes outside sentences (binary UBX/RTCM, line noise) are counted as garbage.
"""

from __future__ import annotations

import datetime as dt
import math
import re
from collections import Counter, deque
from dataclasses import dataclass
from typing import TYPE_CHECKING

from pynmeagps import GET, NMEAMessage
from pynmeagps.nmeahelpers import calc_checksum, get_parts

from sovkit.clock import ClockFit
from sovkit.drivers.gnss.epoch import (
    BAD_CHECKSUM,
    DECODED,
    MALFORMED,
    TIMED,
    VALID,
    Epoch,
    EpochAssembler,
    GnssSolution,
    Sentence,
    merge,
)
from sovkit.drivers.gnss.messages import (
    FIX_SCHEMA,
    QUALITY_SCHEMA,
    SENTENCE_SCHEMA,
    VELOCITY_SCHEMA,
    SentenceCodec,
    encode_fix,
    encode_quality,
    encode_velocity,
    fix_message,
    quality_message,
    velocity_message,
)
from sovkit.drivers.gnss.time import UtcResolver, gnss_clock, time_of_day_ns
from sovkit.record import Record, TopicSpec
from sovkit.schemas.raw import SCHEMA as RAW_SCHEMA
from sovkit.schemas.raw import RawChunkCodec

if TYPE_CHECKING:
    from sovkit.drivers.gnss.config import NmeaSerialConfig

CANDIDATE = re.compile(rb"\$[^\r\n$]*")
HEADER = re.compile(rb"\$[A-Z][A-Z0-9]{1,9}[,*]")
NOT_PRINTABLE = re.compile(rb"[^\x20-\x7e]")
HEX = frozenset("0123456789abcdefABCDEF")
MAX_SENTENCE = 512  # NMEA says 82; high-precision and proprietary sentences run longer


class SentenceFramer:
    """Split a byte stream into ``$...`` candidates ending at CR/LF (or cut by the next ``$``).

    ``bytes_in == garbage_bytes + line_end_bytes + candidate bytes + pending`` at all times.
    """

    def __init__(self) -> None:
        self._buf = b""
        self.bytes_in = 0
        self.garbage_bytes = 0
        self.line_end_bytes = 0

    @property
    def pending(self) -> int:
        """Bytes of an unfinished sentence kept for the next chunk."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[tuple[bytes, bool]]:
        """Candidates completed by ``data`` as (text without line end, ended by CR/LF)."""
        self.bytes_in += len(data)
        buf = self._buf + data if self._buf else data
        self._buf = b""
        out: list[tuple[bytes, bool]] = []
        pos, n = 0, len(buf)
        for m in CANDIDATE.finditer(buf):
            start, end = m.span()
            if start > pos:
                self._between(buf[pos:start])
            if end == n:
                if end - start > MAX_SENTENCE:
                    out.append((buf[start:end], False))
                    pos = end
                    break
                self._buf = buf[start:]
                return out
            out.append((buf[start:end], buf[end] != 0x24))
            pos = end
        if pos < n:
            self._between(buf[pos:])
        return out

    def flush(self) -> list[tuple[bytes, bool]]:
        """The unfinished sentence, if any, as a cut-short candidate."""
        rest, self._buf = self._buf, b""
        return [(rest, False)] if rest else []

    def _between(self, chunk: bytes) -> None:
        ends = chunk.count(b"\r") + chunk.count(b"\n")
        self.line_end_bytes += ends
        self.garbage_bytes += len(chunk) - ends


def decode_sentence(raw: bytes, complete: bool, host_ns: int) -> Sentence | None:
    """Verdict and decoded message of one candidate; None if it is not a sentence at all."""
    head = HEADER.match(raw)
    if head is None:
        return None
    address = raw[1 : head.end() - 1].decode()
    split = 1 if address[0] == "P" else 2  # proprietary: P + maker + type
    talker, msgid = address[:split], address[split:]
    if not complete or len(raw) > MAX_SENTENCE or NOT_PRINTABLE.search(raw):
        return Sentence(raw, host_ns, MALFORMED, talker, msgid)
    text = raw.decode()
    star = text.rfind("*")
    if star < 0 or len(text) - star != 3 or not HEX.issuperset(text[star + 1 :]):
        return Sentence(raw, host_ns, MALFORMED, talker, msgid)
    content, _, _, payload, checksum = get_parts(text)
    if calc_checksum(content) != checksum.upper():
        return Sentence(raw, host_ns, BAD_CHECKSUM, talker, msgid)
    if msgid not in DECODED:
        return Sentence(raw, host_ns, VALID, talker, msgid)
    try:
        msg = NMEAMessage(talker, msgid, GET, payload=payload, checksum=checksum)
    except Exception:  # a third-party parser on untrusted input: any failure is a rejection
        return Sentence(raw, host_ns, MALFORMED, talker, msgid)
    tod = None
    if msgid in TIMED:
        t = getattr(msg, "time", "")
        if isinstance(t, dt.time):
            tod = time_of_day_ns(t)
    return Sentence(raw, host_ns, VALID, talker, msgid, msg, tod)


def _to_host(fit: ClockFit, device_ns: int) -> int:
    """``ClockFit.to_host`` for one value, without numpy's per-call cost (same arithmetic)."""
    dev = device_ns - fit.dev_ref
    return fit.host_ref + dev + round(float(dev) * fit.drift + fit.offset_ns)


@dataclass(slots=True)
class _Held:
    sol: GnssSolution
    utc_ns: int
    date_source: str
    device_ns: int
    segment: int
    provisional_ns: int  # stamp with the fit at close time (used if the segment is gone)
    sequence: int
    missed: int


class NmeaProtocol:
    """Bytes in, records out: sentences, merged epochs, clock-mapped stamps, counters."""

    def __init__(self, config: NmeaSerialConfig) -> None:
        c = self.config = config
        p = c.topic_prefix
        self.fix_topic, self.velocity_topic = f"{p}/fix", f"{p}/velocity"
        self.quality_topic, self.nmea_topic, self.raw_topic = f"{p}/quality", f"{p}/nmea", f"{p}/raw"
        fid = c.frame_id
        self.frame_id = fid
        self._codecs = {
            VALID: SentenceCodec(fid),
            BAD_CHECKSUM: SentenceCodec(f"{fid}_bad_checksum"),
            MALFORMED: SentenceCodec(f"{fid}_malformed"),
        }
        self._raw_codec = RawChunkCodec(fid)
        self.framer = SentenceFramer()
        self.assembler = EpochAssembler(end_msgid=c.epoch_end, timeout_ns=int(c.epoch_timeout_s * 1e9))
        self.utc = UtcResolver(week_rollover=c.week_rollover)
        self.clock = gnss_clock()
        self.hold_ns = int(c.hold_seconds * 1e9)
        self.latency_ns = int(c.output_latency_ms * 1e6)
        self._held: deque[_Held] = deque()
        self._deltas: deque[int] = deque(maxlen=16)
        self._last_utc: int | None = None
        self._last_talker = ""
        self._last_quality: int | None = None
        self.last_gga: bytes | None = None  # the latest valid GGA with a fix, for NTRIP casters
        self.last: GnssSolution | None = None
        self.verdicts: Counter[str] = Counter()
        self.quality_counts: Counter[int] = Counter()
        self.chunks = self.sentences = self.sentence_bytes = self.not_sentences = 0
        self.epochs = self.fixes = self.epoch_index = self.epochs_missed = 0
        self.epochs_without_position = self.talker_changes = self.quality_changes = 0

    def describe(self) -> list[TopicSpec]:
        """Fix, velocity, quality, sentence (and raw chunk) topics."""
        specs = [
            TopicSpec(self.fix_topic, FIX_SCHEMA),
            TopicSpec(self.velocity_topic, VELOCITY_SCHEMA),
            TopicSpec(self.quality_topic, QUALITY_SCHEMA),
            TopicSpec(self.nmea_topic, SENTENCE_SCHEMA),
        ]
        if self.config.log_raw:
            specs.append(TopicSpec(self.raw_topic, RAW_SCHEMA))
        return specs

    def feed(self, data: bytes, host_ns: int) -> list[Record]:
        """Push one chunk as read from the link at ``host_ns``."""
        out: list[Record] = []
        if self.config.log_raw:
            out.append(Record(self.raw_topic, host_ns, host_ns, self._raw_codec.encode(host_ns, data), self.chunks))
            self.chunks += 1
        self._closed(self.assembler.poll(host_ns), host_ns, out)
        for raw, complete in self.framer.feed(data):
            closed = self._sentence(raw, complete, host_ns, out)
            if closed:
                self._closed(closed, host_ns, out)
        if self._held:
            out.extend(self._release(host_ns))
        return out

    def poll(self, host_ns: int) -> list[Record]:
        """Close an epoch after the configured silence and release held epochs (timer)."""
        for epoch in self.assembler.poll(host_ns):
            self._close(epoch)
        return self._release(host_ns)

    def flush(self, host_ns: int) -> list[Record]:
        """Everything still pending (end of recording)."""
        out: list[Record] = []
        for raw, complete in self.framer.flush():
            self._closed(self._sentence(raw, complete, host_ns, out), host_ns, out)
        self._closed(self.assembler.flush(), host_ns, out)
        out.extend(self._release(host_ns, everything=True))
        return out

    def stats(self) -> dict[str, float | int | str]:
        """Counters for diagnostics and the session summary."""
        last, f, v = self.last, self.framer, self.verdicts
        out: dict[str, float | int | str] = {
            "sentences": self.sentences,
            "crc_errors": v[BAD_CHECKSUM],
            "rejected": v[MALFORMED],
            "garbage_bytes": f.garbage_bytes + self.not_sentences,
            "epochs": self.epochs,
            "fixes": self.fixes,
            "epochs_missed": self.epochs_missed,
            "late_sentences": self.assembler.late,
            "talker_changes": self.talker_changes,
            "quality_changes": self.quality_changes,
            "quality_counts": ",".join(f"{q}:{n}" for q, n in sorted(self.quality_counts.items())),
            "resets": self.clock.resets,
            "midnight_rollovers": self.utc.midnight_rollovers,
            "week_rollovers_fixed": self.utc.week_rollovers_fixed,
            **self.clock.counters(),
        }
        if last is not None:
            out.update(
                fix_quality=last.quality,
                satellites=last.satellites,
                hdop=last.hdop if math.isfinite(last.hdop) else "",
                age_of_corrections_s=last.age_s if math.isfinite(last.age_s) else "",
            )
        return out

    # internals -----------------------------------------------------------------------

    def _sentence(self, raw: bytes, complete: bool, host_ns: int, out: list[Record]) -> list[Epoch]:
        s = decode_sentence(raw, complete, host_ns)
        if s is None:
            self.not_sentences += len(raw)
            return []
        verdict = s.verdict
        self.verdicts[verdict] += 1
        self.sentence_bytes += len(raw)
        text = raw.decode() if verdict != MALFORMED else raw[:MAX_SENTENCE].decode("ascii", "backslashreplace")
        data = self._codecs[verdict].encode(host_ns, text)
        out.append(Record(self.nmea_topic, host_ns, host_ns, data, self.sentences))
        self.sentences += 1
        if verdict != VALID:
            return []
        if s.msgid == "GGA" and isinstance(q := getattr(s.msg, "quality", ""), int) and q > 0:
            self.last_gga = raw + b"\r\n"
        return self.assembler.add(s)

    def _closed(self, epochs: list[Epoch], host_ns: int, out: list[Record]) -> None:
        """Merge closed epochs and emit what may leave the hold, in stream order."""
        if epochs:
            for epoch in epochs:
                self._close(epoch)
            out.extend(self._release(host_ns))

    def _close(self, epoch: Epoch) -> None:
        sol = merge(epoch)
        if not sol.has_position:
            self.epochs_without_position += 1
            return
        utc, source = self.utc.resolve(sol.tod_ns, sol.date, sol.date_source, sol.first_host_ns)
        missed = self._missed(utc)
        self.epochs_missed += missed
        self.epoch_index += missed
        obs = self.clock.observe(utc, sol.first_host_ns)
        provisional = _to_host(self.clock.fit_for(obs.segment), obs.device_ns)
        self._held.append(_Held(sol, utc, source, obs.device_ns, obs.segment, provisional, self.epoch_index, missed))
        self.epoch_index += 1
        self.epochs += 1
        self.fixes += sol.valid
        self.quality_counts[sol.quality] += 1
        if self._last_talker and sol.position_talker != self._last_talker:
            self.talker_changes += 1
        if self._last_quality is not None and sol.quality != self._last_quality:
            self.quality_changes += 1
        self._last_talker, self._last_quality, self.last = sol.position_talker, sol.quality, sol

    def _missed(self, utc: int) -> int:
        """Epochs skipped before ``utc``, from the shortest recent epoch interval."""
        last, self._last_utc = self._last_utc, utc
        if last is None or utc <= last:
            return 0
        self._deltas.append(utc - last)
        period = min(self._deltas)
        return max(0, round((utc - last) / period) - 1) if period >= 1_000_000 else 0

    def _release(self, now_ns: int, *, everything: bool = False) -> list[Record]:
        out: list[Record] = []
        held, fid = self._held, self.frame_id
        while held and (everything or now_ns - held[0].sol.last_host_ns >= self.hold_ns):
            h = held.popleft()
            try:
                stamp = _to_host(self.clock.fit_for(h.segment), h.device_ns)
            except KeyError:  # that clock segment was dropped after many resets
                stamp = h.provisional_ns
            stamp -= self.latency_ns
            sol, log_time, seq = h.sol, h.sol.last_host_ns, h.sequence & 0xFFFFFFFF
            fix = encode_fix(fix_message(sol, stamp, fid, self.config.uere))
            out.append(Record(self.fix_topic, log_time, stamp, fix, seq))
            vel = velocity_message(sol, stamp, fid, self.config.speed_std_mps)
            if vel is not None:
                out.append(Record(self.velocity_topic, log_time, stamp, encode_velocity(vel), seq))
            q = quality_message(sol, stamp, fid, utc_ns=h.utc_ns, date_source=h.date_source, missed=h.missed)
            out.append(Record(self.quality_topic, log_time, stamp, encode_quality(q), seq))
        return out
