"""A fake RTK GNSS receiver: NMEA through a pty at the receiver's timing.

Two sources: a trajectory (CSV, see :func:`load_trajectory`; positions, speed, course and
fix quality over time, with RTK noise per fix type) streamed at ``rate`` Hz on the UTC
grid of the host clock, or a real NMEA log replayed burst by burst at its own epoch
timing (``speed`` x faster, pauses capped at ``max_gap_s``; the replay starts when a
reader has opened the port, so the whole log gets through). Faults (bad checksums, cut
sentences, binary garbage, unplugging) are injected on request. Whatever the host writes
to the port (init commands, RTCM corrections) is kept, and everything goes into the report.
"""

from __future__ import annotations

import json
import os
import random
import re
import select
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from pynmeagps import NMEAReader

from sovkit.drivers.gnss.epoch import TIMED
from sovkit.drivers.gnss.time import DAY_NS, time_of_day_ns
from sovkit.sim.fakes.pty import PtyLink
from sovkit.sim.fakes.timing import sleep_until
from sovkit.sim.world.nmea import Trajectory, TrajectorySource, epoch_sentences, noisy_epoch
from sovkit.timebase import HOST, now_ns

SENTENCE = re.compile(rb"\$[^\r\n$]*(?:\r\n|\r|\n)?")
JUNK = [b for b in range(256) if b not in b"$\r\n"]  # binary that cannot start or end a sentence
COMMENT = re.compile(rb"(?m)^#[^\r\n]*\r?\n")  # gpsd's notes in its regression logs


@dataclass
class GnssFaults:
    """Faults to inject; counts refer to sentences (checksums) or epochs (the rest)."""

    bad_checksum_every: int = 0  # corrupt the checksum of every Nth sentence
    truncate_every: int = 0  # cut the last sentence of every Nth epoch in half (no line end)
    garbage_every: int = 0  # binary bytes (no '$', CR, LF) before every Nth epoch
    unplug_at: float | None = None  # seconds after start: cable pulled
    unplug_for: float = 1.0


@dataclass
class Burst:
    """The bytes a receiver sends for one epoch (replay) and the epoch's time of day."""

    tod_ns: int | None
    data: list[bytes] = field(default_factory=list)


def strip_comments(data: bytes) -> bytes:
    """Drop gpsd's ``#`` comment lines from a regression log."""
    return COMMENT.sub(b"", data)


def _tod(raw: bytes) -> int | None:
    try:
        msg = NMEAReader.parse(raw.rstrip(b"\r\n"))
    except Exception:  # a bad or unknown sentence has no usable time
        return None
    t = getattr(msg, "time", None) if msg is not None and msg.msgID in TIMED else None
    return time_of_day_ns(t) if t is not None and not isinstance(t, str) else None


def split_bursts(data: bytes) -> list[Burst]:
    """Cut a log into epochs: a sentence with a new UTC time starts one; the rest follows."""
    bursts: list[Burst] = []
    loose: list[bytes] = []
    cur: Burst | None = None
    pos = 0
    for m in SENTENCE.finditer(data):
        if m.start() > pos:
            loose.append(data[pos : m.start()])
        pos = m.end()
        tok = m.group()
        tod = _tod(tok)
        if tod is None:
            loose.append(tok)
        elif cur is None:
            cur = Burst(tod, [*loose, tok])
            loose = []
        elif tod == cur.tod_ns:
            cur.data += [*loose, tok]
            loose = []
        else:
            cur.data += loose
            bursts.append(cur)
            cur, loose = Burst(tod, [tok]), []
    if pos < len(data):
        loose.append(data[pos:])
    if cur is not None:
        cur.data += loose
        bursts.append(cur)
    elif loose:
        bursts.append(Burst(None, loose))
    return bursts


def corrupt_checksum(sentence: bytes) -> bytes:
    """The same sentence with a wrong checksum (None of its text changes)."""
    m = re.search(rb"\*([0-9A-Fa-f])([0-9A-Fa-f])(\r?\n?|\r)$", sentence)
    if m is None:
        return sentence
    digit = b"0123456789ABCDEF"[(int(m.group(1), 16) + 1) % 16 : (int(m.group(1), 16) + 1) % 16 + 1]
    return sentence[: m.start(1)] + digit + sentence[m.end(1) :]


@dataclass
class FakeGnssReport:
    """What the fake sent; written as JSON by ``--report``."""

    source: str  # "trajectory" or the replayed log's path
    rate: float
    timebase_anchor_realtime_ns: int
    timebase_anchor_monotonic_ns: int
    faults: dict[str, Any]
    epochs: list[dict[str, Any]] = field(default_factory=list)  # per epoch / burst
    sentences: int = 0  # sentences sent (delivered or not)
    corrupted: list[int] = field(default_factory=list)  # sentence indices with a bad checksum
    truncated: list[int] = field(default_factory=list)  # sentence indices cut in half
    garbage_bytes: int = 0
    unplugs: list[list[int]] = field(default_factory=list)  # [unplug ns, replug ns]
    host_data_hex: str = ""  # everything the host wrote to the port
    corrections_bytes: int = 0

    def save(self, path: str | Path) -> None:
        """Write JSON."""
        Path(path).write_text(json.dumps(asdict(self)))


class FakeGnss:
    """Stream a receiver's NMEA to ``link`` in real time (trajectory or log replay)."""

    def __init__(
        self,
        link: str | Path,
        *,
        rate: float = 20.0,
        trajectory: TrajectorySource | None = None,
        nmea_log: str | Path | None = None,
        speed: float = 1.0,
        max_gap_s: float = 2.0,
        sentences: tuple[str, ...] = ("GGA", "RMC", "VTG", "GST", "ZDA"),
        talker: str = "GN",
        latency_ms: float = 20.0,
        jitter_ms: float = 0.0,
        noise: float = 1.0,
        need_corrections: bool = False,
        faults: GnssFaults | None = None,
        seed: int = 0,
        settle_s: float = 0.2,
    ) -> None:
        self.pty = PtyLink(link)
        self.rate, self.speed, self.max_gap_s = rate, speed, max_gap_s
        self.trajectory: TrajectorySource = trajectory or Trajectory.default()
        self.log_path = Path(nmea_log) if nmea_log is not None else None
        self.sentence_types, self.talker = sentences, talker
        self.latency_ns, self.jitter_ns = int(latency_ms * 1e6), int(jitter_ms * 1e6)
        self.noise, self.need_corrections = noise, need_corrections
        self.faults = faults or GnssFaults()
        self.rng = random.Random(seed)
        self.settle_ns = int(settle_s * 1e9)
        self.stop_event = threading.Event()
        self.utc0: int | None = None  # UTC ns of the first epoch: trajectory times are relative to it
        self._host_data = bytearray()
        self._last_host_ns: int | None = None  # when the host last sent RTCM3 (a frame preamble 0xD3)
        self._connected_since: int | None = None
        self._unplug_ns: int | None = None
        self._replug_ns: int | None = None
        self._k_sentence = 0
        self.report = FakeGnssReport(
            str(self.log_path) if self.log_path else "trajectory",
            rate,
            HOST.anchor_realtime_ns,
            HOST.anchor_monotonic_ns,
            asdict(self.faults),
        )

    def stop(self) -> None:
        """End :meth:`run` from another thread."""
        self.stop_event.set()

    def run(self, seconds: float | None = None) -> FakeGnssReport:
        """Plug in, wait for a reader, stream until done, ``seconds`` or :meth:`stop`; unplug."""
        self.pty.plug()
        start = now_ns()
        if self.faults.unplug_at is not None:
            self._unplug_ns = start + int(self.faults.unplug_at * 1e9)
        try:
            if self.log_path is not None:
                self._replay(start, seconds)
            else:
                self._stream(start, seconds)
            self._drain()
        finally:
            self._take_host_data()
            self.pty.unplug()
            rep = self.report
            rep.host_data_hex = self._host_data.hex()
        return self.report

    # trajectory ----------------------------------------------------------------------

    def _stream(self, start: int, seconds: float | None) -> None:
        period = round(1e9 / self.rate)
        utc0 = -(-start // period) * period + period  # the next epoch on the UTC grid
        self.utc0 = utc0
        end = None if seconds is None else start + int(seconds * 1e9)
        traj = self.trajectory
        k = 0
        while not self.stop_event.is_set():
            utc = utc0 + k * period
            t = (utc - utc0) / 1e9
            if (end is not None and utc > end) or (end is None and t > traj.duration):
                break
            truth = traj.state(t)
            quality = truth.quality
            if self.need_corrections and quality in (4, 5) and not self._corrections_fresh(utc):
                quality = 1
            age = self._age_s(utc, truth.age_s, quality)
            epoch = noisy_epoch(truth, utc, quality, self.rng, scale=self.noise, age_s=age)
            data = epoch_sentences(epoch, truth.talker or self.talker, self.sentence_types)
            pieces = [p.group() for p in SENTENCE.finditer(data)]
            send_at = utc + self.latency_ns + (self.rng.randrange(self.jitter_ns) if self.jitter_ns else 0)
            sent = self._send(k, send_at, pieces)
            self.report.epochs.append(
                {
                    "k": k,
                    "utc_ns": utc,
                    "quality": epoch.quality,
                    "lat": epoch.lat,
                    "lon": epoch.lon,
                    "alt": epoch.alt,
                    "speed_mps": epoch.speed_mps,
                    "course_deg": epoch.course_deg,
                    "true_lat": truth.lat,
                    "true_lon": truth.lon,
                    "true_alt": truth.alt,
                    "talker": truth.talker or self.talker,
                    **sent,
                }
            )
            k += 1

    def _corrections_fresh(self, utc: int) -> bool:
        self._take_host_data()
        return self._last_host_ns is not None and utc - self._last_host_ns < 5_000_000_000

    def _age_s(self, utc: int, planned: float | None, quality: int) -> float | None:
        if self.need_corrections and quality in (2, 4, 5) and self._last_host_ns is not None:
            return max(0.0, (utc - self._last_host_ns) / 1e9)
        if planned is not None:
            return planned
        return 1.0 if quality in (2, 4, 5) else None

    # log replay ----------------------------------------------------------------------

    def _replay(self, start: int, seconds: float | None) -> None:
        assert self.log_path is not None
        bursts = split_bursts(strip_comments(self.log_path.read_bytes()))
        end = None if seconds is None else start + int(seconds * 1e9)
        while not self.pty.reader_present and not self.stop_event.is_set():  # a log is replayed whole
            if end is not None and now_ns() > end:
                return
            time.sleep(0.005)
        self._connected_since = now_ns()
        send_at = self._connected_since + self.settle_ns
        prev: int | None = None
        for k, burst in enumerate(bursts):
            if self.stop_event.is_set():
                break
            if prev is not None and burst.tod_ns is not None:
                dt_ns = (burst.tod_ns - prev) % DAY_NS
                send_at += min(int(dt_ns / self.speed), int(self.max_gap_s * 1e9))
            if burst.tod_ns is not None:
                prev = burst.tod_ns
            if end is not None and send_at > end:
                break
            sent = self._send(k, send_at, burst.data)
            self.report.epochs.append({"k": k, "tod_ns": burst.tod_ns, **sent})

    # sending -------------------------------------------------------------------------

    def _send(self, k: int, send_at: int, pieces: list[bytes]) -> dict[str, Any]:
        """Apply faults, wait, write one burst; returns what happened to it."""
        f, rep = self.faults, self.report
        out = []
        first = self._k_sentence
        corrupted, truncated, garbage = len(rep.corrupted), len(rep.truncated), rep.garbage_bytes
        for i, piece in enumerate(pieces):
            if not piece.startswith(b"$"):
                out.append(piece)
                continue
            idx = self._k_sentence
            self._k_sentence += 1
            sent = piece
            if f.bad_checksum_every and idx % f.bad_checksum_every == f.bad_checksum_every - 1:
                sent = corrupt_checksum(piece)
                if sent != piece:
                    rep.corrupted.append(idx)
            if f.truncate_every and k % f.truncate_every == f.truncate_every - 1 and i == len(pieces) - 1:
                rep.truncated.append(idx)
                sent = sent[: max(2, len(sent) // 2)]
            out.append(sent)
        if f.garbage_every and k % f.garbage_every == 0:
            junk = bytes(self.rng.choice(JUNK) for _ in range(self.rng.randint(1, 64)))
            rep.garbage_bytes += len(junk)
            out.insert(0, junk)
        data = b"".join(out)
        self._sleep_until(send_at)
        self._plugging(send_at)
        present = self.pty.reader_present
        if not present:
            self._connected_since = None
        elif self._connected_since is None:
            self._connected_since = send_at
        since = self._connected_since
        settled = present and since is not None and send_at - since >= self.settle_ns
        ok = settled and self._write(data)
        self._take_host_data()
        rep.sentences = self._k_sentence
        return {
            "written_ns": now_ns(),
            "delivered": ok,
            "first_sentence": first,
            "sentences": self._k_sentence - first,
            "corrupted": rep.corrupted[corrupted:],
            "truncated": rep.truncated[truncated:],
            "garbage_bytes": rep.garbage_bytes - garbage,
        }

    def _write(self, data: bytes) -> bool:
        """Write all of ``data``, waiting while the reader is behind (a UART does not drop bytes)."""
        view = memoryview(data)
        deadline = now_ns() + 2_000_000_000
        while view and self.pty.master is not None and now_ns() < deadline:
            try:
                view = view[os.write(self.pty.master, view) :]
            except BlockingIOError:
                select.select([], [self.pty.master], [], 0.05)
            except OSError:
                break
        self.pty.bytes_dropped += len(view)
        return not view

    def _plugging(self, t: int) -> None:
        if self._unplug_ns is not None and t >= self._unplug_ns:
            self._drain()
            self.pty.unplug()
            self._replug_ns = t + int(self.faults.unplug_for * 1e9)
            self.report.unplugs.append([t, self._replug_ns])
            self._unplug_ns, self._connected_since = None, None
        if self._replug_ns is not None and t >= self._replug_ns:
            self.pty.plug()
            self._replug_ns = None

    def _take_host_data(self) -> None:
        data = self.pty.read_available()
        while data:
            self._host_data += data
            if b"\xd3" in data:  # corrections, not an init command
                self._last_host_ns = now_ns()
            self.report.corrections_bytes = len(self._host_data)
            data = self.pty.read_available()

    def _drain(self) -> None:
        """Give the reader time to take what was written (closing the master discards it)."""
        if self.pty.reader_present:
            time.sleep(0.15)
            self._take_host_data()

    def _sleep_until(self, t_ns: int) -> None:
        sleep_until(t_ns, self.stop_event, serve=self._take_host_data, max_sleep=0.02)
