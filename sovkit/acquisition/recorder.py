"""The recorder: open every device of a rig, stream records into one MCAP log, end cleanly.

Drivers run in their own threads and hand batches of records to a queue; this thread
is the only one that writes. SIGINT and SIGTERM end the drive the same way the duration
does: drivers stop and flush, the queue drains, the summary is written. Records a driver
hands over after the final drain (a thread that did not stop in time) are counted per
device as ``records_lost_at_stop``; a driver whose ``stats()`` raises is reported with
``stats_error`` instead of ending the recording.
"""

from __future__ import annotations

import json
import logging
import platform
import queue
import signal
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

from sovkit import __version__
from sovkit.acquisition.config import RigConfig
from sovkit.acquisition.diagnostics import SPEC as DIAG_SPEC
from sovkit.acquisition.diagnostics import diagnostics_record
from sovkit.acquisition.live import RecordListener
from sovkit.acquisition.writer import LogWriter, WriteError
from sovkit.configtools import redact_yaml, to_dict
from sovkit.drivers.base import Driver
from sovkit.drivers.registry import driver_class
from sovkit.errors import DeviceError
from sovkit.record import Record, TopicSpec
from sovkit.timebase import HOST, now_ns

log = logging.getLogger(__name__)
SUMMARY_METADATA = "sov_session_summary"
SESSION_METADATA = "sov_session"


@dataclass
class RecordingResult:
    """What happened during one recording."""

    path: Path
    messages: int
    seconds: float
    stopped_by: str
    devices: dict[str, dict[str, Any]] = field(default_factory=dict)
    error: str = ""


class _Sink:
    """The drivers' way into the queue; once closed, what arrives is counted as lost, per device."""

    def __init__(self, q: queue.SimpleQueue[Sequence[Record]]) -> None:
        self._queue = q
        self._lock = threading.Lock()
        self._open = True
        self.lost: dict[str, int] = {}

    def emitter(self, name: str) -> Callable[[Sequence[Record]], None]:
        """The ``emit`` of driver ``name``."""

        def emit(records: Sequence[Record]) -> None:
            with self._lock:
                if self._open:
                    self._queue.put(records)
                else:
                    if name not in self.lost:
                        log.warning("%s: records after the end of the log are counted as lost", name)
                    self.lost[name] = self.lost.get(name, 0) + len(records)

        return emit

    def close(self) -> None:
        """From now on records are counted, not queued (called before the final drain)."""
        with self._lock:
            self._open = False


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
        listener: RecordListener | None = None,
    ) -> None:
        self.rig = rig
        self.out = Path(out)
        self.rig_text = rig_text
        self.drivers = list(drivers) if drivers is not None else build_drivers(rig)
        self.diagnostics_period_ns = int(diagnostics_period * 1e9)
        self._queue: queue.SimpleQueue[Sequence[Record]] = queue.SimpleQueue()
        self._sink = _Sink(self._queue)
        self._stop = threading.Event()
        self.stopped_by = ""
        self.listener = listener  # live view: gets each written batch, must not block

    @property
    def lost_at_stop(self) -> dict[str, int]:
        """Records each driver handed over after the final drain (in the summary if before it)."""
        return dict(self._sink.lost)

    def request_stop(self, reason: str = "request") -> None:
        """Ask the recording to end (thread- and signal-safe)."""
        if not self.stopped_by:
            self.stopped_by = reason
        self._stop.set()

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        self.request_stop(signal.Signals(signum).name)

    def run(self, duration: float | None = None, on_tick: Callable[[int], None] | None = None) -> RecordingResult:
        """Record; installs SIGINT/SIGTERM handlers when called from the main thread."""
        old: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                old[signum] = signal.signal(signum, self._on_signal)
        try:
            return self._run(duration, on_tick)
        finally:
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

    def _run(self, duration: float | None, on_tick: Callable[[int], None] | None) -> RecordingResult:
        self._open_all()
        out = self.rig.output
        try:
            writer = LogWriter(
                self.out, compression=out.compression, chunk_size=out.chunk_size, flush_seconds=out.flush_seconds
            )
        except Exception:
            for d in self.drivers:
                d.stop()
            raise
        start = now_ns()
        self._write_session(writer, start)
        for d in self.drivers:
            for spec in d.describe():
                writer.register(spec)
        writer.register(DIAG_SPEC)
        self._notify([*(s for d in self.drivers for s in d.describe()), DIAG_SPEC])
        for d in self.drivers:
            d.start(self._sink.emitter(d.name))
        error = ""
        end_at = None if duration is None else start + int(duration * 1e9)
        previous: dict[str, dict[str, Any]] = {}
        next_diag = start + self.diagnostics_period_ns
        diag_seq = 0
        try:
            while not self._stop.is_set():
                self._drain(writer, timeout=0.05)
                t = now_ns()
                if t >= next_diag:
                    stats = self._stats()
                    diag = diagnostics_record(t, stats, previous, diag_seq)
                    writer.write(diag)
                    self._notify([diag])
                    previous, diag_seq = stats, diag_seq + 1
                    next_diag += self.diagnostics_period_ns
                    if on_tick is not None:
                        on_tick(writer.messages)
                writer.maybe_flush(t)
                if end_at is not None and t >= end_at:
                    self.request_stop("duration")
        except WriteError as exc:
            error = str(exc)
            self.request_stop("write error")
        finally:
            for d in self.drivers:
                d.stop()
            self._sink.close()  # a driver still running after stop: its later records are counted
        if not error:
            try:
                self._drain(writer, timeout=0.0)
                stats = self._stats()
                writer.write(diagnostics_record(now_ns(), stats, previous, diag_seq))
                self._write_summary(writer, start, stats)
                writer.finish()
            except WriteError as exc:
                error = str(exc)
        if error:
            writer.finish()  # after a failure: just closes the file
        stats = self._stats()
        result = RecordingResult(self.out, writer.messages, (now_ns() - start) / 1e9, self.stopped_by, stats, error)
        if error:
            raise WriteError(error)
        return result

    def _drain(self, writer: LogWriter, timeout: float) -> None:
        q = self._queue
        try:
            batch = q.get(timeout=timeout) if timeout > 0 else q.get_nowait()
        except queue.Empty:
            return
        while True:
            writer.write_many(batch)
            self._notify(batch)
            try:
                batch = q.get_nowait()
            except queue.Empty:
                return

    def _notify(self, items: Sequence[Record] | Sequence[TopicSpec]) -> None:
        """Hand topics or a written batch to the listener; one that fails is dropped, the log goes on."""
        if self.listener is None or not items:
            return
        try:
            if isinstance(items[0], TopicSpec):
                self.listener.on_specs(items)  # type: ignore[arg-type]
            else:
                self.listener.on_records(items)  # type: ignore[arg-type]
        except Exception:
            log.exception("live listener failed; recording continues without it")
            self.listener = None

    def _stats(self) -> dict[str, dict[str, Any]]:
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

    def _write_session(self, writer: LogWriter, start: int) -> None:
        writer.add_metadata(SESSION_METADATA, session_metadata(self.rig, start))
        if self.rig_text:
            rig_text = redact_yaml(self.rig_text, self.rig)  # no secret enters the log
            writer.add_attachment("rig.yaml", "application/yaml", rig_text.encode(), start)
        for d in self.drivers:  # optional hook: files a driver's data depends on (DBC, calibration)
            attachments = getattr(d, "attachments", None)
            for name, media_type, data in attachments() if attachments is not None else ():
                writer.add_attachment(name, media_type, data, start)

    def _write_summary(self, writer: LogWriter, start: int, stats: dict[str, dict[str, Any]]) -> None:
        writer.add_metadata(SUMMARY_METADATA, summary_metadata(start, now_ns(), self.stopped_by, stats))


def session_metadata(rig: RigConfig, start: int) -> dict[str, str]:
    """The ``sov_session`` metadata of a log of ``rig`` started at ``start`` (also used by `sov simulate`)."""
    return {
        "rig": rig.rig,
        "vehicle": rig.vehicle,
        "operator": rig.operator,
        "notes": rig.notes,
        "start_ns": str(start),
        "timebase": "realtime anchored once, advanced by CLOCK_MONOTONIC",
        "timebase_anchor_realtime_ns": str(HOST.anchor_realtime_ns),
        "timebase_anchor_monotonic_ns": str(HOST.anchor_monotonic_ns),
        "host": platform.node(),
        "sovkit_version": __version__,
        "devices": json.dumps({n: to_dict(c) for n, c in rig.devices.items()}),
        "geometry": json.dumps(to_dict(rig.geometry)),
    }


def summary_metadata(start: int, end: int, stopped_by: str, stats: dict[str, dict[str, Any]]) -> dict[str, str]:
    """The ``sov_session_summary`` metadata: span, why it stopped, final driver counters."""
    return {"start_ns": str(start), "end_ns": str(end), "stopped_by": stopped_by, "devices": json.dumps(stats)}
