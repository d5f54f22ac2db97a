"""``sov recover``: a valid, indexed, summary-bearing log from a truncated one (or a session).

A crash or power cut leaves a log that ends inside a chunk or after the last flushed one,
without the summary section. :func:`recover` reads every whole record in file order (the
``mcap`` library's :class:`StreamReader`, which is what the library offers for files
without a summary; the cut tail is where it stops), copies schemas, channels, messages,
metadata and attachments into a new file with ``mcap``'s :class:`Writer` (which writes the
indexes and the summary), and re-derives the decoded tire and GNSS messages that the
drivers still held (their stamping hold) from the raw topics with the drivers' own
protocol code, built from the log's ``sov_session`` device configs. A re-derived message
is paired with the logged one by identity (log time and sequence: the host receive time of
its raw chunk and the device's sample or epoch counter), not by count: what the log holds
is compared byte for byte (the report says whether the re-derivation reproduces the
recorder exactly), and what it lacks is added, both the hold the crash cut off and records
the recorder shed mid-drive; none is added twice. Every chunk's CRC is checked with
``mcap``'s own chunk reader: a corrupt chunk is counted and left out, never copied. The
broken file is only read.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer as McapWriter

from sovkit import __version__
from sovkit.acquisition.metadata import SESSION_METADATA
from sovkit.acquisition.writer import COMPRESSION, PROFILE, fsync_dir
from sovkit.configtools import build
from sovkit.drivers.registry import config_class
from sovkit.errors import ConfigError, LogExistsError, LogFormatError, SovError
from sovkit.record import Record

RECOVERY_METADATA = "sov_recovery"
MAGIC = b"\x89MCAP0\r\n"
Feed = Callable[[bytes, int], list[Record]]
Key = tuple[int, int]  # (log time, sequence): a decoded message's identity


def unfinished_logs(directory: Path, limit: int = 2000) -> list[Path]:
    """``*.mcap`` files in ``directory`` that do not end with the MCAP magic (cut short)."""
    out = []
    try:
        candidates = sorted(directory.glob("*.mcap"))[:limit]
    except OSError:
        return []
    for p in candidates:
        try:
            with p.open("rb") as f:
                head = f.read(8)
                size = p.stat().st_size
                f.seek(max(size - 8, 0))
                tail = f.read(8)
        except OSError:
            continue
        if head == MAGIC and (size < 16 or tail != MAGIC):
            out.append(p)
    return out


@dataclass
class _Derive:
    """A device's protocol fed from its raw topic, with the pairing against the log's decoded messages."""

    feed: Feed
    flush: Callable[[int], list[Record]]
    raw_topic: str
    last_host: int = 0
    derived: dict[str, dict[Key, Record]] = field(default_factory=dict)  # re-derived, not (yet) seen in the log
    logged: dict[str, dict[Key, bytes]] = field(default_factory=dict)  # in the log, not (yet) re-derived

    def add_derived(self, records: list[Record], report: RecoveryReport) -> None:
        for r in records:
            if r.topic == self.raw_topic:
                continue
            key = (r.log_time, r.sequence)
            data = self.logged.get(r.topic, {}).pop(key, None)
            if data is None:
                self.derived.setdefault(r.topic, {})[key] = r
            else:
                report.compare(r.topic, r.data, data)

    def add_logged(self, topic: str, rec: Message, report: RecoveryReport) -> None:
        key = (rec.log_time, rec.sequence)
        r = self.derived.get(topic, {}).pop(key, None)
        if r is None:
            self.logged.setdefault(topic, {})[key] = rec.data
        else:
            report.compare(topic, r.data, rec.data)


def _protocols(session: dict[str, str]) -> list[tuple[str, _Derive]]:
    """(device name, derivation) for every tire/GNSS device whose raw topic the log holds."""
    out = []
    for name, cfg in json.loads(session.get("devices", "{}") or "{}").items():
        kind = cfg.get("kind")
        try:
            config = build(config_class(kind), cfg, f"devices.{name}")
        except (SovError, ValueError, KeyError):
            continue
        if kind == "tire-serial":
            from sovkit.drivers.tire.serial import TireSerialProtocol

            ps = TireSerialProtocol(config)
            out.append((name, _Derive(_chunks(ps.feed), ps.flush, ps.raw_topic)))
        elif kind == "nmea-serial" and config.log_raw:
            from sovkit.drivers.gnss.nmea import NmeaProtocol

            pn = NmeaProtocol(config)
            out.append((name, _Derive(_chunks(pn.feed), pn.flush, pn.raw_topic)))
        elif kind == "tire-can":
            out.append((name, _can(config)))
    return out


def _chunks(feed: Feed) -> Feed:
    """Feed the bytes of each raw chunk message at its stamp.

    The frame_id is read from each message (a codec built for another frame_id reads its
    length field as data: 4 bytes in front of every tire chunk, nothing of a GNSS one).
    """
    from sovkit.schemas.raw import decode_chunk

    def f(message: bytes, _log_time: int) -> list[Record]:
        host, data = decode_chunk(message)
        return feed(data, host)

    return f


def _can(config: Any) -> _Derive:
    import can

    from sovkit.drivers.tire.can_protocol import TireCanProtocol

    p = TireCanProtocol(
        config.layout(),
        wheel=config.wheel,
        calibration=config.calibration,
        rate=config.rate,
        hold_ns=int(config.hold_seconds * 1e9),
        fd=config.fd,
        link_latency_ns=round(config.link_latency_us * 1000),
    )

    def feed(message: bytes, _log_time: int) -> list[Record]:
        fr = p.raw_codec.decode(message)
        msg = can.Message(
            arbitration_id=fr.arbitration_id,
            data=fr.data,
            dlc=fr.dlc,
            is_remote_frame=fr.is_rtr,
            is_extended_id=fr.is_extended,
            is_error_frame=fr.is_error,
            is_fd=fr.is_fd,
            bitrate_switch=fr.brs,
            error_state_indicator=fr.esi,
        )
        return p.feed_many([(msg, fr.stamp_ns)])

    return _Derive(feed, p.flush, p.raw_topic)


@dataclass
class RecoveryReport:
    """What came back and what did not."""

    sources: list[str]
    out: str
    messages: Counter[str] = field(default_factory=Counter)  # copied from the broken log, per topic
    rederived: Counter[str] = field(default_factory=Counter)  # re-derived from raw and added, per topic
    compared: Counter[str] = field(default_factory=Counter)
    mismatched: Counter[str] = field(default_factory=Counter)
    unmatched: Counter[str] = field(default_factory=Counter)  # logged decoded messages the re-derivation never made
    corrupt_chunks: list[str] = field(default_factory=list)  # '<source>: chunk at <offset>: why', left out
    truncated: list[str] = field(default_factory=list)  # per source: where it was cut ('' when complete)
    skipped: list[str] = field(default_factory=list)  # '<part>: why' for a newest part with nothing to read
    bytes_lost: int = 0  # bytes after the last whole record
    last_raw_ns: dict[str, int] = field(default_factory=dict)

    def compare(self, topic: str, derived: bytes, logged: bytes) -> None:
        """A re-derived message and the logged one of the same identity."""
        self.compared[topic] += 1
        if derived != logged:
            self.mismatched[topic] += 1

    def format(self) -> str:
        """Human-readable report."""
        lines = [f"recovered {sum(self.messages.values())} messages into {self.out}"]
        for src, cut in zip(self.sources, self.truncated, strict=True):
            lines.append(f"  {src}: " + (f"cut short ({cut})" if cut else "complete"))
        for skipped in self.skipped:
            lines.append(f"  skipped {skipped} (the newest part: the drive ended right after a cut)")
        for bad in self.corrupt_chunks:
            lines.append(f"  corrupt chunk left out: {bad}")
        if self.unmatched:
            lines.append(f"  logged decoded messages not re-derived: {dict(self.unmatched)}")
        lines.append(f"{'topic':<36} {'kept':>9} {'re-derived':>11} {'checked':>8} {'differ':>7}")
        for t in sorted(set(self.messages) | set(self.rederived)):
            lines.append(
                f"{t:<36} {self.messages[t]:>9} {self.rederived[t]:>11} {self.compared[t]:>8} {self.mismatched[t]:>7}"
            )
        lost = ", ".join(f"{t} after {ns} ns" for t, ns in sorted(self.last_raw_ns.items()))
        lines.append(
            f"lost: {self.bytes_lost} bytes of the cut tail (the chunk that was open at the crash); "
            f"raw data ends: {lost or 'no raw topics'}"
        )
        return "\n".join(lines)


def _records(path: Path, report: RecoveryReport) -> Iterator[Any]:
    """Every whole record of ``path`` in file order; a chunk whose CRC (or content) is bad is counted and skipped."""
    with path.open("rb") as f:
        it = iter(StreamReader(f, emit_chunks=True, validate_crcs=False).records)
        good = 0
        while True:
            at = f.tell()
            try:
                rec = next(it)
            except StopIteration:
                report.truncated.append("")
                return
            except Exception as exc:  # a cut inside a record: mcap, zstd or struct errors
                if not good:
                    raise LogFormatError(f"{path}: not a readable MCAP log ({exc})") from exc
                report.truncated.append(f"{type(exc).__name__}: {exc}")
                report.bytes_lost += path.stat().st_size - good
                return
            good = f.tell()
            if isinstance(rec, Footer):
                report.truncated.append("")
                return
            if isinstance(rec, Chunk):
                try:
                    inner = breakup_chunk(rec, validate_crc=True)  # mcap's own check of the chunk's CRC
                except Exception as exc:  # CRC mismatch, or a corrupt compressed stream
                    report.corrupt_chunks.append(f"{path}: chunk near byte {at}: {type(exc).__name__}: {exc}")
                    continue
                yield from inner
            else:
                yield rec


def recover(sources: list[Path], out: Path, *, compression: str = "zstd") -> RecoveryReport:
    """Copy every readable record of ``sources`` (one log or a session's parts) into ``out``; re-derive held data.

    The newest part of a session that is missing or holds no whole record (a kill right after
    a cut) is skipped and reported. ``out`` is written under a temporary name and appears
    only once it is whole: a failed recovery leaves nothing behind.
    """
    if out.exists():
        raise LogExistsError(f"{out} exists already, not overwriting.")
    if any(out.resolve() == s.resolve() for s in sources):
        raise ConfigError(f"{out}: the output must not be the broken log")
    if not out.parent.is_dir():
        raise ConfigError(f"{out}: no such directory {out.parent}")
    report = RecoveryReport([str(s) for s in sources], str(out))
    tmp = out.with_name(f".{out.name}.{os.urandom(4).hex()}.partial")  # hidden, beside it (same file system)
    try:
        with tmp.open("xb") as f:
            _Copy(McapWriter(f, compression=COMPRESSION[compression]), report).run(sources)
            f.flush()
            os.fsync(f.fileno())
        _publish(tmp, out)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    return report


def _publish(tmp: Path, out: Path) -> None:
    """Give ``tmp`` the name ``out`` (never replacing a file that appeared meanwhile) and make it durable."""
    try:
        os.link(tmp, out)
    except FileExistsError as exc:
        raise LogExistsError(f"{out} exists already, not overwriting.") from exc
    except OSError:  # a file system without hard links (FAT)
        if out.exists():
            raise LogExistsError(f"{out} exists already, not overwriting.") from None
        os.rename(tmp, out)
    else:
        tmp.unlink()
    fsync_dir(out.parent)


def _skip_reason(src: Path) -> str:
    """Why the newest part holds nothing to recover ('' when it may)."""
    if not src.is_file():
        return "missing"
    size = src.stat().st_size
    return f"empty ({size} bytes)" if size <= len(MAGIC) else ""


@dataclass
class _Copy:
    """The records of every source into one writer, with the re-derivation of what the hold kept."""

    w: McapWriter
    report: RecoveryReport
    schema_ids: dict[tuple[str, bytes], int] = field(default_factory=dict)
    channel_ids: dict[str, int] = field(default_factory=dict)
    derives: dict[str, _Derive] = field(default_factory=dict)
    by_raw: dict[str, _Derive] = field(default_factory=dict)
    decoded_of: dict[str, _Derive] = field(default_factory=dict)
    seen_metadata: set[tuple[str, str]] = field(default_factory=set)
    seen_attachments: set[str] = field(default_factory=set)

    def run(self, sources: list[Path]) -> None:
        """Start, copy each source (skipping an empty or missing newest part), re-derive, finish."""
        self.w.start(profile=PROFILE, library=f"sovkit {__version__} (sov recover)")
        for i, src in enumerate(sources):
            newest = len(sources) > 1 and i == len(sources) - 1
            why = _skip_reason(src) if newest else ""
            if not why and not src.is_file():
                raise LogFormatError(f"{src}: no such log" + (" (a part of the session)" if len(sources) > 1 else ""))
            try:
                if not why:
                    self.source(src)
            except LogFormatError as exc:  # nothing of it could be read (raised before its first record)
                if not newest:
                    raise
                why = str(exc).removeprefix(f"{src}: ")
            if why:
                self.report.skipped.append(f"{src}: {why}")
                self.report.sources.remove(str(src))
        self.rederive()
        r = self.report
        self.w.add_metadata(
            RECOVERY_METADATA,
            {
                "sources": json.dumps(r.sources),
                "skipped": json.dumps(r.skipped),
                "truncated": json.dumps(r.truncated),
                "bytes_lost": str(r.bytes_lost),
                "rederived": json.dumps(dict(r.rederived)),
                "mismatched": json.dumps(dict(r.mismatched)),
                "unmatched": json.dumps(dict(r.unmatched)),
                "corrupt_chunks": str(len(r.corrupt_chunks)),
            },
        )
        self.w.finish()  # type: ignore[no-untyped-call]

    def source(self, src: Path) -> None:
        """Every whole record of one file."""
        schemas: dict[int, Schema] = {}
        topics: dict[int, str] = {}
        for rec in _records(src, self.report):
            if isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                topics[rec.id] = rec.topic
                self.channel(rec, schemas.get(rec.schema_id))
            elif isinstance(rec, Message):
                self.message(topics[rec.channel_id], rec)
            elif isinstance(rec, Metadata):
                self.metadata(rec)
            elif isinstance(rec, Attachment) and rec.name not in self.seen_attachments:
                self.seen_attachments.add(rec.name)
                self.w.add_attachment(rec.create_time, rec.log_time, rec.name, rec.media_type, rec.data)
            if self.derives and not self.decoded_of:
                self.decoded_of = _decoded_topics(self.derives)

    def channel(self, rec: Channel, s: Schema | None) -> None:
        if rec.topic in self.channel_ids:
            return
        key = (s.name, s.data) if s else ("", b"")
        if s is not None and key not in self.schema_ids:
            self.schema_ids[key] = self.w.register_schema(s.name, s.encoding, s.data)
        self.channel_ids[rec.topic] = self.w.register_channel(
            rec.topic, rec.message_encoding, self.schema_ids.get(key, 0), dict(rec.metadata)
        )

    def message(self, topic: str, rec: Message) -> None:
        self.w.add_message(self.channel_ids[topic], rec.log_time, rec.data, rec.publish_time, rec.sequence)
        self.report.messages[topic] += 1
        d = self.by_raw.get(topic)
        if d is not None:
            d.add_derived(d.feed(rec.data, rec.log_time), self.report)
            d.last_host = rec.log_time
            self.report.last_raw_ns[topic] = rec.log_time
        elif topic in self.decoded_of:
            self.decoded_of[topic].add_logged(topic, rec, self.report)

    def metadata(self, rec: Metadata) -> None:
        mkey = (rec.name, json.dumps(dict(rec.metadata), sort_keys=True))
        if mkey not in self.seen_metadata:
            self.seen_metadata.add(mkey)
            self.w.add_metadata(rec.name, dict(rec.metadata))
        if rec.name == SESSION_METADATA and not self.derives:
            for name, d in _protocols(dict(rec.metadata)):
                self.derives[name] = self.by_raw[d.raw_topic] = d

    def rederive(self) -> None:
        """Add what the hold had not released when the log was cut."""
        for d in self.derives.values():
            d.add_derived(d.flush(d.last_host), self.report)
            for topic, left in d.derived.items():
                if topic not in self.channel_ids:
                    continue
                for r in left.values():
                    self.w.add_message(self.channel_ids[topic], r.log_time, r.data, r.publish_time, r.sequence)
                    self.report.rederived[topic] += 1
            for topic, left_logged in d.logged.items():
                if left_logged:
                    self.report.unmatched[topic] += len(left_logged)


def _decoded_topics(derives: dict[str, _Derive]) -> dict[str, _Derive]:
    """Decoded topic -> its derivation (tire accel; GNSS fix, velocity, quality, nmea)."""
    out: dict[str, _Derive] = {}
    for d in derives.values():
        prefix = d.raw_topic.rsplit("/", 1)[0]
        names = ("accel",) if prefix.startswith("/tire/") else ("fix", "velocity", "quality", "nmea")
        for n in names:
            out[f"{prefix}/{n}"] = d
    return out
