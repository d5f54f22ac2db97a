"""The recorder: open every device of a rig, stream records into one log (or parts), end cleanly.

Threads: each driver reads its device and puts batches into a :class:`RecordQueue`
(bounded in bytes; camera frames shed first, then decoded topics, never raw bytes; never
blocks a reader). One writer thread takes from it (raw first), writes the session's
parts, flushes raw data to disk within ``output.flush_seconds`` and hands every written
batch to the *listeners* (a non-blocking fan-out, e.g. a live view). The calling thread
controls: once a second ``/diagnostics`` (drivers, queue, drops, disk), the disk guard and
the status callback; labels from the operator; SIGINT/SIGTERM, the duration, the disk
guard or a write error end the drive the same way: drivers stop and flush, the queue
drains, the summary is written. Records a driver hands over after the final drain (a
thread that did not stop in time) are counted per device as ``records_lost_at_stop``; a
driver whose ``stats()`` raises is reported with ``stats_error`` instead of ending the
recording.
"""

from __future__ import annotations

import logging
import signal
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any

from sovkit.acquisition.config import RigConfig, check_environment
from sovkit.acquisition.diagnostics import SPEC as DIAG_SPEC
from sovkit.acquisition.diagnostics import diagnostics_record
from sovkit.acquisition.guard import RESERVE_BYTES, DiskGuard, DiskState, FreeSpace, Reserve, statvfs_free
from sovkit.acquisition.heap import TRIM_PERIOD_S, heap_stats, trim, tune
from sovkit.acquisition.labels import SPEC as LABEL_SPEC
from sovkit.acquisition.labels import label_record
from sovkit.acquisition.live import RecordListener
from sovkit.acquisition.metadata import SESSION_METADATA, SUMMARY_METADATA, session_metadata, summary_metadata
from sovkit.acquisition.queue import CAMERA, DECODED, KEEP, RecordQueue, size_of
from sovkit.acquisition.session import SessionWriter
from sovkit.acquisition.summary import DriveSummary
from sovkit.acquisition.writer import LogWriter, WriteError
from sovkit.configtools import redact_yaml
from sovkit.drivers.base import Driver
from sovkit.drivers.registry import driver_class
from sovkit.errors import DeviceError, SovError
from sovkit.record import Record, TopicSpec
from sovkit.timebase import now_ns

if TYPE_CHECKING:
    from sovkit.acquisition.online import OnlinePredictor

__all__ = [
    "SESSION_METADATA",
    "SUMMARY_METADATA",
    "Recorder",
    "RecordingResult",
    "Status",
    "session_metadata",
    "summary_metadata",
]
log = logging.getLogger(__name__)
Listener = Callable[[Sequence[Record]], None]
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)  # SIGHUP: the terminal or SSH session is gone
TAKE_BYTES = 4 << 20  # the writer takes at most this much per turn, so a slow disk sheds while it writes
# The writer takes at most every TAKE_INTERVAL_S (unless a backlog waits or the drive ends): a
# batch of a few frames per turn, not one turn per frame. It is inside the flush margin's slack.
TAKE_INTERVAL_S = 0.03
# the control loop (diagnostics, disk guard, duration, writer watch) wakes at least this often; it
# woke every 20 ms before, 50 wakes a second of the recorder's ~300
CONTROL_WAKE_S = 0.1


@dataclass
class RecordingResult:
    """What happened during one recording."""

    path: Path
    messages: int
    seconds: float
    stopped_by: str
    devices: dict[str, dict[str, Any]] = field(default_factory=dict)
    error: str = ""
    drops: dict[str, int] = field(default_factory=dict)
    topics: dict[str, int] = field(default_factory=dict)
    files: list[Path] = field(default_factory=list)
    summary: DriveSummary | None = None

    @property
    def exit_code(self) -> int:
        """0 complete, 3 degraded, 4 lost data (see :mod:`.summary`)."""
        return self.summary.exit_code if self.summary is not None else 4


@dataclass
class Status:
    """A snapshot for the live view (once a second)."""

    elapsed_s: float
    topics: dict[str, int]
    drops: dict[str, int]
    devices: dict[str, dict[str, Any]]
    disk: DiskState
    bytes_written: int
    part: int
    file: str
    queue_bytes: int
    label: dict[str, str]
    online: str = ""  # the online predictor's line (``--predict``)


class _Sink:
    """The drivers' way into the queue; once closed, what arrives is counted as lost, per device."""

    def __init__(self, q: RecordQueue, tap: Callable[[Sequence[Record]], None] | None = None) -> None:
        self._queue = q
        self._tap = tap  # also gets every batch (the online predictor: a put_nowait)
        self._lock = threading.Lock()
        self._open = True
        self.lost: dict[str, int] = {}

    def emitter(self, name: str) -> Callable[[Sequence[Record]], None]:
        """The ``emit`` of driver ``name``."""

        def emit(records: Sequence[Record]) -> None:
            with self._lock:
                if self._open:
                    self._queue.put(records)
                    if self._tap is not None:
                        self._tap(records)
                    return
                if name not in self.lost:
                    log.warning("%s: records after the end of the log are counted as lost", name)
                self.lost[name] = self.lost.get(name, 0) + len(records)

        return emit

    def put_if_open(self, records: Sequence[Record]) -> bool:
        """Queue records of the recorder itself (labels) unless the log is closing; False then."""
        with self._lock:
            if self._open:
                self._queue.put(records)
                if self._tap is not None:
                    self._tap(records)
            return self._open

    def close(self) -> None:
        """From now on records are counted, not queued (called before the final drain)."""
        with self._lock:
            self._open = False


def one_line(exc: BaseException, where: str) -> str:
    """A sovkit error's message, or ``where: Type: message`` for anything else, on one line."""
    text = str(exc) if isinstance(exc, SovError) else f"{where}: {type(exc).__name__}: {exc}"
    return " ".join(text.split())


def build_drivers(rig: RigConfig) -> list[Driver]:
    """One driver per device in the rig."""
    return [driver_class(cfg.kind)(name, cfg) for name, cfg in rig.devices.items()]


class Recorder:
    """Record a rig to ``out`` until ``duration`` seconds passed or :meth:`request_stop`."""

    def __init__(
        self,
        rig: RigConfig,
        out: str | Path,
        *,
        rig_text: str = "",
        drivers: Sequence[Driver] | None = None,
        diagnostics_period: float = 1.0,
        free_space: FreeSpace | None = None,
        listener: RecordListener | None = None,
        online: OnlinePredictor | None = None,
    ) -> None:
        check_environment(rig)  # a missing password_env: refuse now, not a drive without corrections
        self.rig = rig
        self.online = online  # live prediction and scoring (``--predict``): gets every batch, publishes its own
        self.out = Path(out)
        self.rig_text = rig_text
        self.drivers = list(drivers) if drivers is not None else build_drivers(rig)
        self.diagnostics_period_ns = int(diagnostics_period * 1e9)
        o = rig.output
        self.queue = RecordQueue(o.queue_bytes)
        self.guard = DiskGuard(
            free_space or statvfs_free(self.out.parent),
            min_free_bytes=o.min_free_bytes,
            warn_minutes=o.warn_minutes,
            chunk_size=o.chunk_size,
        )
        self.listeners: list[Listener] = []
        self.listener = listener  # live view: gets the topics, then each written batch; must not block
        if listener is not None:
            self.listeners.append(listener.on_records)
        self._sink = _Sink(self.queue, online.tap if online is not None else None)
        self._stop = threading.Event()
        self.stopped_by = ""
        self.error = ""
        self._on_tick: Callable[[Status], None] | None = None
        self.session: SessionWriter | None = None
        self.reserve: Reserve | None = None  # room for the end of the log, released just before the summary
        self.start_ns = 0
        self.label = {"road_type": rig.labels.road_type, "lighting": rig.labels.lighting, "text": ""}
        self._label_seq = 0
        self._label_lock = threading.Lock()  # keys arrive on their own thread

    # control ----------------------------------------------------------------------------

    @property
    def lost_at_stop(self) -> dict[str, int]:
        """Records each driver handed over after the final drain (in the summary if before it)."""
        return dict(self._sink.lost)

    def request_stop(self, reason: str = "request") -> None:
        """Ask the recording to end (thread- and signal-safe)."""
        if not self.stopped_by:
            self.stopped_by = reason
        self._stop.set()

    def topic_specs(self) -> list[TopicSpec]:
        """Every topic the recording writes: the drivers', /diagnostics, /sov/labels, the online ones."""
        return [*(sp for d in self.drivers for sp in d.describe()), DIAG_SPEC, LABEL_SPEC, *self._online_specs()]

    def add_listener(self, listener: Listener) -> None:
        """Call ``listener(batch)`` with every written batch, from the writer thread; it must not block."""
        self.listeners.append(listener)

    def set_label(self, *, road_type: str | None = None, lighting: str | None = None, text: str = "") -> Record | None:
        """Change the road type / lighting (or mark an event with ``text``) from now on; written to /sov/labels.

        Thread-safe. Returns the record, or None once the drive has ended (the log is being
        closed: the label would not be in it, so nothing changes).
        """
        with self._label_lock:
            t = now_ns()
            label = dict(self.label)
            if road_type is not None:
                label["road_type"] = road_type
            if lighting is not None:
                label["lighting"] = lighting
            label["text"] = text
            rec = label_record(t, label["road_type"], label["lighting"], text, self._label_seq)
            if not self._sink.put_if_open((rec,)):
                return None
            self.label = label
            self._label_seq += 1
            return rec

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.request_stop(signal.Signals(signum).name)

    def run(self, duration: float | None = None, on_tick: Callable[[Status], None] | None = None,
            on_start: Callable[[], None] | None = None) -> RecordingResult:  # fmt: skip
        """Record; installs SIGINT/SIGTERM/SIGHUP handlers when called from the main thread.

        ``on_start`` is called once the log is open, the start label written and the drivers
        started (e.g. to take the terminal's keys: a key typed earlier would precede the start).
        """
        old: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                old[signum] = signal.signal(signum, self._on_signal)
        try:
            return self._run(duration, on_tick, on_start)
        finally:
            if self.reserve is not None:
                self.reserve.release()
            for old_signum, handler in old.items():
                signal.signal(old_signum, handler)

    def _open_all(self) -> None:
        opened: list[Driver] = []
        try:
            for d in self.drivers:
                d.open()
                opened.append(d)
        except DeviceError:
            for d in opened:
                d.stop()
            raise

    def _run(self, duration: float | None, on_tick: Callable[[Status], None] | None,
             on_start: Callable[[], None] | None = None) -> RecordingResult:  # fmt: skip
        self._open_all()
        o = self.rig.output
        self.start_ns = start = now_ns()
        tune()  # chunk buffers from the heap, not fresh pages each chunk (trimmed every TRIM_PERIOD_S)
        try:
            self.session = session = SessionWriter(
                self.out,
                start,
                compression=o.compression,
                chunk_size=o.chunk_size,
                flush_seconds=o.flush_seconds,
                split_bytes=o.split_bytes,
                split_seconds=o.split_seconds,
                grace_ns=int((self._hold_seconds() + 1.0) * 1e9),
                write_delay=o.write_delay,
                fsync_delays=o.fsync_delays,
                durable=lambda topic: self.queue.class_of(topic) == KEEP,
                on_open=self._write_session,
            )
            for spec in self.topic_specs():
                session.register(spec)
        except Exception:
            for d in self.drivers:
                d.stop()
            raise
        self.reserve = Reserve(self.out.parent, self.out.stem, o.chunk_size + RESERVE_BYTES)
        self.guard.check(now_ns(), session.bytes_written, 0)  # the first reading: the writer's estimate starts here
        writer = threading.Thread(target=self._write_loop, name="sov-writer", daemon=True)
        writer.start()
        if self.label["road_type"] or self.label["lighting"]:
            self.set_label(text="start")
        if self.listener is not None:
            try:
                self.listener.on_specs(self.topic_specs())
            except Exception:  # a listener must never stop the recording
                log.exception("live listener failed; recording continues without it")
                self.listeners.remove(self.listener.on_records)
        if self.online is not None:
            self.online.start(self._sink.put_if_open)
        for d in self.drivers:
            d.start(self._sink.emitter(d.name))
        end_at = None if duration is None else start + int(duration * 1e9)
        previous: dict[str, dict[str, Any]] = {}
        next_diag = start + self.diagnostics_period_ns
        diag_seq = 0
        next_trim = start + int(TRIM_PERIOD_S * 1e9)
        self._on_tick = on_tick
        try:
            if on_start is not None:
                try:
                    on_start()
                except Exception:  # like the status output: never ends the drive
                    log.warning("start callback failed; recording continues", exc_info=True)
            while not self._stop.wait(_idle_s(now_ns(), next_diag, end_at)):
                t = now_ns()
                if t >= next_diag:
                    stats = self._stats(t)
                    self.queue.put((diagnostics_record(t, stats, previous, diag_seq),))
                    previous, diag_seq = stats, diag_seq + 1
                    next_diag += self.diagnostics_period_ns
                    if t >= next_trim:
                        trim()  # freed frames and chunk buffers back to the system: the RSS stays flat
                        next_trim = t + int(TRIM_PERIOD_S * 1e9)
                    if self.guard.state.stop:
                        self.request_stop("disk guard")
                    self._tick(t)
                if end_at is not None and t >= end_at:
                    self.request_stop("duration")
                if not writer.is_alive():
                    self._failed("writer thread ended unexpectedly", "writer error")
        except Exception as exc:  # a bug in the control loop: the log is still finished below
            log.exception("recorder control loop failed")
            self._failed(f"recorder: {type(exc).__name__}: {exc}", "recorder error")
        finally:
            for d in self.drivers:
                d.stop()
            if self.online is not None:
                self.online.stop()  # the last realised windows scored while the log is open
            self._sink.close()  # a driver still running after stop: its later records are counted
            t = now_ns()
            self.queue.put((diagnostics_record(t, self._stats(t), previous, diag_seq),))
            self.queue.close()
            writer.join()
            self._count_undrained()
        devices = self._stats(now_ns(), check_disk=False)
        drops = self.queue.drops()
        self.reserve.release()  # its room is for the open chunk, the indexes and the summary
        try:  # also after a writer failure: parts that can still be written get the summary
            session.finish([(SUMMARY_METADATA, summary_metadata(start, now_ns(), self.stopped_by, devices, drops))])
        except Exception as exc:  # the drive's result is still reported
            self.error = self.error or (
                str(exc) if isinstance(exc, SovError) else f"finish: {type(exc).__name__}: {exc}"
            )
            session.abort()
        for name, lost in self.lost_at_stop.items():  # a thread that did not stop may have handed over more since
            devices.setdefault(name, {})["records_lost_at_stop"] = lost
        summary = DriveSummary(session.topic_counts(), drops, devices, self.stopped_by, self.error)
        return RecordingResult(
            self.out,
            session.messages,
            (now_ns() - start) / 1e9,
            self.stopped_by,
            devices,
            self.error,
            drops,
            session.topic_counts(),
            session.paths,
            summary,
        )

    def _tick(self, t: int) -> None:
        """The status callback; one that raises (a closed pipe, a gone terminal) is dropped, the drive goes on."""
        if self._on_tick is None:
            return
        try:
            self._on_tick(self.status(t))
        except Exception:
            log.warning("status output failed; recording continues without it", exc_info=True)
            self._on_tick = None

    def _failed(self, error: str, reason: str) -> None:
        """End the drive after data was lost (exit 4)."""
        if not self.error:
            self.error = error
        self.request_stop(reason)

    def _count_undrained(self) -> None:
        """Records a dead writer left in the queue: counted as lost."""
        while not self.queue.empty():
            self.queue.unaccept(self.queue.take_some(0.0, TAKE_BYTES))

    def _online_specs(self) -> list[Any]:
        return self.online.specs() if self.online is not None else []

    def _hold_seconds(self) -> float:
        return max((float(getattr(c, "hold_seconds", 0.0)) for c in self.rig.devices.values()), default=0.0)

    # writer thread ------------------------------------------------------------------------

    def _write_loop(self) -> None:
        q, session = self.queue, self.session
        assert session is not None
        taken = time.monotonic()
        while True:
            rest = taken + TAKE_INTERVAL_S - time.monotonic()
            if rest > 0 and not q.closed and q.bytes < TAKE_BYTES:
                time.sleep(rest)
            batch = q.take_some(0.02, TAKE_BYTES)
            taken = time.monotonic()
            if self.error:  # after a write error nothing more can be written: count it as lost
                if batch:
                    q.unaccept(batch)
            elif batch:
                batch = self._fit(batch)
                try:
                    session.write_many(batch)
                    t = now_ns()
                    session.tick(t)
                    if self.guard.note(t, session.bytes_written, q.bytes):
                        self.request_stop("disk guard")
                except Exception as exc:  # any writer failure ends the drive, reported
                    self._write_failed(exc, batch)
                    continue
                for listener in self.listeners:
                    try:
                        listener(batch)
                    except Exception:  # a listener must never stop the recording
                        log.exception("recorder listener failed; removed")
                        self.listeners.remove(listener)
            else:
                try:
                    session.tick(now_ns())
                except Exception as exc:
                    self._write_failed(exc, [])
            if q.closed and q.empty():
                return

    def _fit(self, batch: list[Record]) -> list[Record]:
        """What of ``batch`` still fits on the disk by the guard's estimate: camera frames shed first, then decoded."""
        guard = self.guard
        if guard.fits(size_of(batch)):
            return batch
        self.request_stop("disk guard")
        kept = batch
        for cls in (CAMERA, DECODED, KEEP):
            kept = [r for r in kept if self.queue.class_of(r.topic) < cls]
            if guard.fits(size_of(kept)):
                break
        ids = {id(r) for r in kept}
        shed = [r for r in batch if id(r) not in ids]
        self.queue.unaccept(shed)  # counted as dropped: the disk is full, not the queue
        return kept

    def _write_failed(self, exc: Exception, batch: Sequence[Record]) -> None:
        """Nothing more is written; what was taken and what is queued is counted as lost (exit 4)."""
        if not isinstance(exc, WriteError | SovError):
            log.error("writer failed", exc_info=exc)
        self._failed(one_line(exc, "writer"), "write error" if isinstance(exc, WriteError) else "writer error")
        self.queue.unaccept(batch)  # some of it may be in the cut-off chunk; counted as lost

    # state --------------------------------------------------------------------------------

    def _device_stats(self) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        for d in self.drivers:
            try:
                stats = dict(d.stats())
            except Exception as exc:  # a driver's counters must not end the recording
                log.exception("%s: stats() failed", d.name)
                stats = {"stats_error": f"{type(exc).__name__}: {exc}"}
            lost = self._sink.lost.get(d.name)
            if lost:
                stats["records_lost_at_stop"] = lost
            out[d.name] = stats
        return out

    def _stats(self, t: int, *, check_disk: bool = True) -> dict[str, dict[str, Any]]:
        out = self._device_stats()
        s, q = self.session, self.queue
        written = s.bytes_written if s is not None else 0
        disk = self.guard.check(t, written, q.bytes) if check_disk else self.guard.state
        rec: dict[str, Any] = {
            "queue_bytes": q.bytes,
            "queue_peak_bytes": q.peak_bytes,
            "dropped": sum(q.dropped.values()),
            **{f"dropped {topic}": n for topic, n in sorted(q.drops().items())},
            "bytes_written": written,
            "part": s.current.index if s is not None else 0,
            "disk_free_bytes": disk.free_bytes,
            "disk_minutes_left": round(disk.minutes_left, 1) if disk.minutes_left is not None else "",
            **heap_stats(),
        }
        if disk.warning:
            rec["warning"] = disk.warning
        if self.error:
            rec["failure"] = self.error
        out["recorder"] = rec
        if self.online is not None:
            out["vtsyn"] = self.online.stats.as_dict()
        return out

    def status(self, t: int | None = None) -> Status:
        """A snapshot of counts, drops, device counters and the disk."""
        t = now_ns() if t is None else t
        s = self.session
        return Status(
            elapsed_s=(t - self.start_ns) / 1e9,
            topics=s.topic_counts() if s is not None else {},
            drops=self.queue.drops(),
            devices=self._device_stats(),
            disk=self.guard.state,
            bytes_written=s.bytes_written if s is not None else 0,
            part=s.current.index if s is not None else 0,
            file=str(s.current.writer.path) if s is not None else str(self.out),
            queue_bytes=self.queue.bytes,
            label=dict(self.label),
            online=self.online.stats.line() if self.online is not None else "",
        )

    def _write_session(self, writer: LogWriter, start: int) -> None:
        writer.add_metadata(SESSION_METADATA, session_metadata(self.rig, self.start_ns))
        if self.rig_text:
            rig_text = redact_yaml(self.rig_text, self.rig)  # no secret enters the log
            writer.add_attachment("rig.yaml", "application/yaml", rig_text.encode(), start)
        for d in self.drivers:  # optional hook: files a driver's data depends on (DBC, calibration)
            attachments = getattr(d, "attachments", None)
            for name, media_type, data in attachments() if attachments is not None else ():
                writer.add_attachment(name, media_type, data, start)


def _idle_s(now: int, next_diag: int, end_at: int | None) -> float:
    """How long the control loop sleeps: to the next diagnostics or the end, at most CONTROL_WAKE_S.

    A stop request wakes it at once; the bound is how soon a dead writer thread is seen.
    """
    due = next_diag if end_at is None else min(next_diag, end_at)
    return min(CONTROL_WAKE_S, max(0.0, (due - now) / 1e9))
