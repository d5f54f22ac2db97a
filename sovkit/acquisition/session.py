"""A drive as one log or as a session of parts cut at the same instant for every topic.

Without splitting, :class:`SessionWriter` writes exactly one file (``out``). With
``split_bytes``/``split_seconds`` it writes ``<name>_0000.mcap``, ``<name>_0001.mcap``, ...
beside ``<name>.session.json`` (the manifest: parts, spans, counts). A cut at host time
``T`` puts every record with ``log_time < T`` in the old part and the rest in the new one,
for every topic alike: the old part stays open for ``grace_ns`` after the cut, so decoded
records that a driver still held at ``T`` reach it. Each part is self-contained: schemas
and channels, the session metadata, the rig and driver attachments, and ``sov_part``
metadata (index, cut times). The last part carries the session summary.

:func:`resolve_parts` turns a file or a manifest into the list of part paths that
``sov info``, ``sov align`` and ``sov recover`` read.
"""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sovkit.acquisition.writer import LogWriter, WriteError, fsync_dir
from sovkit.errors import LogExistsError, LogFormatError
from sovkit.record import LOG_TIME, Record, TopicSpec

MANIFEST_SUFFIX = ".session.json"
PART_METADATA = "sov_part"
MAX_PARTS = 10_000


def part_path(out: Path, index: int) -> Path:
    """``<name>_<index:04d>.mcap`` beside ``out``."""
    return out.with_name(f"{out.stem}_{index:04d}{out.suffix or '.mcap'}")


def manifest_path(out: Path) -> Path:
    """``<name>.session.json`` beside ``out``."""
    return out.with_name(out.stem + MANIFEST_SUFFIX)


def resolve_parts(path: str | Path, *, missing_ok: bool = False) -> list[Path]:
    """The log files of ``path``: a manifest's parts in order (``missing_ok``: also those not on disk), or the file."""
    p = Path(path)
    if not p.name.endswith(MANIFEST_SUFFIX):
        return [p]
    try:
        manifest = json.loads(p.read_text(encoding="utf-8"))
        parts = [p.with_name(str(part["file"])) for part in manifest["parts"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise LogFormatError(f"{p}: not a readable session manifest ({exc})") from exc
    if not parts:
        raise LogFormatError(f"{p}: the session has no parts")
    missing = [str(q) for q in parts if not q.is_file()]
    if missing and not missing_ok:
        raise LogFormatError(f"{p}: missing parts: {', '.join(missing)}")
    return parts


@dataclass
class Part:
    """One file of the session."""

    writer: LogWriter
    index: int
    start_ns: int  # the cut it starts at (host time; the session start for the first)
    end_ns: int | None = None  # the cut it ends at
    first_ns: int | None = None
    last_ns: int | None = None

    def entry(self) -> dict[str, Any]:
        """Its manifest entry."""
        w = self.writer
        return {
            "file": w.path.name,
            "index": self.index,
            "cut_start_ns": self.start_ns,
            "cut_end_ns": self.end_ns,
            "first_log_ns": self.first_ns,
            "last_log_ns": self.last_ns,
            "messages": w.messages,
            "bytes": w.size,
            "topics": dict(sorted(w.topic_counts.items())),
            "finished": w.finished and not w.failed,
        }


@dataclass
class SessionWriter:
    """Route records into parts; ``tick(now)`` cuts and flushes; ``finish(summary)`` ends the session."""

    out: Path
    start_ns: int
    compression: str = "zstd"
    chunk_size: int = 1 << 20
    flush_seconds: float = 0.5
    split_bytes: int = 0
    split_seconds: float = 0.0
    grace_ns: int = 2_000_000_000
    write_delay: float = 0.0
    fsync_delays: Sequence[float] = ()  # test hook of the first part (see LogWriter)
    durable: Callable[[str], bool] | None = None
    on_open: Callable[[LogWriter, int], None] | None = None  # session metadata, attachments of a new part
    specs: list[TopicSpec] = field(default_factory=list)
    parts: list[Part] = field(default_factory=list)
    late: int = 0  # records older than a cut that came after the old part closed

    def __post_init__(self) -> None:
        self.out = Path(self.out)
        self.split = bool(self.split_bytes or self.split_seconds)
        self._prev: Part | None = None
        if self.split:
            for p in (part_path(self.out, 0), manifest_path(self.out)):
                if p.exists():
                    raise LogExistsError(f"{p} exists already, not overwriting.")
        self.current = self._open(0, self.start_ns)

    # parts ------------------------------------------------------------------------------

    def _open(self, index: int, start_ns: int) -> Part:
        path = part_path(self.out, index) if self.split else self.out
        w = LogWriter(
            path,
            compression=self.compression,
            chunk_size=self.chunk_size,
            flush_seconds=self.flush_seconds,
            write_delay=self.write_delay,
            durable=self.durable,
            fsync_delays=self.fsync_delays if index == 0 else (),
        )
        try:
            if self.split:
                w.add_metadata(
                    PART_METADATA, {"session": self.out.stem, "index": str(index), "cut_start_ns": str(start_ns)}
                )
            if self.on_open is not None:
                self.on_open(w, start_ns)
            for spec in self.specs:
                w.register(spec)
        except BaseException:  # a part that could not be set up holds no record: not left behind
            with contextlib.suppress(WriteError):
                w.finish()
            with contextlib.suppress(OSError):
                path.unlink()
            raise
        part = Part(w, index, start_ns)
        self.parts.append(part)
        return part

    def register(self, spec: TopicSpec) -> None:
        """A topic for this and every later part."""
        if all(s.topic != spec.topic for s in self.specs):
            self.specs.append(spec)
        for part in (self._prev, self.current):
            if part is not None and not part.writer.finished:
                part.writer.register(spec)

    @property
    def writers(self) -> list[LogWriter]:
        """The open writers (old part during its grace time, current part)."""
        return [p.writer for p in (self._prev, self.current) if p is not None]

    @property
    def bytes_written(self) -> int:
        """Bytes of every part so far."""
        return sum(p.writer.size for p in self.parts)

    @property
    def messages(self) -> int:
        """Messages in every part so far."""
        return sum(p.writer.messages for p in self.parts)

    def topic_counts(self) -> dict[str, int]:
        """Messages per topic over every part."""
        out: dict[str, int] = {}
        for p in list(self.parts):  # copies: the writer thread adds parts and topics meanwhile
            for t, n in p.writer.topic_counts.copy().items():
                out[t] = out.get(t, 0) + n
        return out

    # data -------------------------------------------------------------------------------

    def write_many(self, records: Sequence[Record]) -> None:
        """Write records to the part their log time belongs to."""
        prev, cur = self._prev, self.current
        if prev is None:
            if cur.index:
                self.late += sum(map(cur.start_ns.__gt__, map(LOG_TIME, records)))
            self._write(cur, records)
            return
        cut = cur.start_ns
        old = [r for r in records if r.log_time < cut]
        self._write(prev, old)
        self._write(cur, [r for r in records if r.log_time >= cut] if old else records)

    def _write(self, part: Part, records: Sequence[Record]) -> None:
        if not records:
            return
        part.writer.write_many(records)
        times = list(map(LOG_TIME, records))
        lo, hi = min(times), max(times)
        part.first_ns = lo if part.first_ns is None else min(part.first_ns, lo)
        part.last_ns = hi if part.last_ns is None else max(part.last_ns, hi)

    def tick(self, now_ns: int, flush_clock_ns: int | None = None) -> bool:
        """Flush what is due, close the old part after its grace, cut when due; True on a cut.

        ``now_ns`` is the time of the records (cuts); ``flush_clock_ns`` the clock flushes
        follow when it is another one (`sov simulate`: wall time while records are simulated).
        """
        for w in self.writers:
            w.maybe_flush(now_ns if flush_clock_ns is None else flush_clock_ns)
        if self._prev is not None and now_ns - self.current.start_ns >= self.grace_ns:
            self._close(self._prev)
            self._prev = None
        if not self.split or self._prev is not None:
            return False
        cur = self.current
        due = (self.split_bytes and cur.writer.size >= self.split_bytes) or (
            self.split_seconds and now_ns - cur.start_ns >= self.split_seconds * 1e9
        )
        if not due:
            return False
        self.cut(now_ns)
        return True

    def cut(self, now_ns: int) -> None:
        """Start the next part at ``now_ns``; records older than that still go to the old one."""
        if len(self.parts) >= MAX_PARTS:
            raise WriteError(f"{self.out}: more than {MAX_PARTS} parts; raise output.split_bytes/split_seconds")
        if self._prev is not None:
            self._close(self._prev)
            self._prev = None
        new = self._open(self.current.index + 1, now_ns)  # if it cannot be opened the current part goes on
        self.current.end_ns = now_ns
        self._prev, self.current = self.current, new
        self.write_manifest(finished=False)

    def _close(self, part: Part, metadata: Iterable[tuple[str, dict[str, str]]] = ()) -> None:
        w = part.writer
        if w.failed:
            w.finish()  # just closes: nothing more can be written to it
        if w.finished:
            return
        for name, data in metadata:
            w.add_metadata(name, data)
        if self.split:
            w.add_metadata(
                PART_METADATA + "_end",
                {"index": str(part.index), "cut_end_ns": str(part.end_ns or ""), "messages": str(w.messages)},
            )
        w.finish()

    def finish(self, metadata: Iterable[tuple[str, dict[str, str]]] = ()) -> None:
        """Close every part (``metadata`` goes into the last) and write the final manifest."""
        try:
            if self._prev is not None:
                self._close(self._prev)
                self._prev = None
            self._close(self.current, metadata)
        finally:
            if self.split:
                self.write_manifest(finished=True)

    def abort(self) -> None:
        """After a write error: close every file as it is (each is cut back to its last whole chunk)."""
        for w in self.writers:
            with contextlib.suppress(WriteError):
                w.finish()
        if self.split:
            with contextlib.suppress(OSError):
                self.write_manifest(finished=False)

    def write_manifest(self, *, finished: bool) -> None:
        """``<name>.session.json``: atomically replaced, durable (the file and then its directory fsynced)."""
        data = {
            "session": self.out.stem,
            "start_ns": self.start_ns,
            "finished": finished,
            "split_bytes": self.split_bytes,
            "split_seconds": self.split_seconds,
            "late_records": self.late,
            "parts": [p.entry() for p in self.parts],
        }
        path = manifest_path(self.out)
        tmp = path.with_name(path.name + ".tmp")
        with tmp.open("w", encoding="utf-8") as f:
            f.write(json.dumps(data, indent=2) + "\n")
            f.flush()
            os.fsync(f.fileno())  # else a power cut can bring back an empty manifest
        os.replace(tmp, path)
        fsync_dir(path.parent)

    @property
    def paths(self) -> list[Path]:
        """Every file written: the parts (and the manifest when split)."""
        files = [p.writer.path for p in self.parts]
        return [*files, manifest_path(self.out)] if self.split else files
