"""NTRIP v1/v2 client (standard library): RTCM3 corrections from a caster to the receiver.

The client runs in its own thread: it reads the caster's sourcetable once to learn whether
the mountpoint wants the rover's position (``nmea`` flag), connects, sends the receiver's
latest GGA when asked (and every ``gga_interval_s``), and hands every correction byte to
``write`` (the receiver's serial port). A dropped connection, a silent caster or a refused
request is retried with exponential backoff for as long as the recording runs.

pygnssutils' ``GNSSNTRIPClient`` was not reused: it discards the corrections that arrive in
the same packet as the response header, gives up after five retries and exposes no byte
counters; ``http.client`` cannot read NTRIP v1's ``ICY 200 OK`` status line.
"""

from __future__ import annotations

import base64
import contextlib
import logging
import os
import socket
import threading
from collections import deque
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal

from sovkit import __version__
from sovkit.configtools import secret
from sovkit.errors import SovError
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)
RATE_WINDOW_NS = 5_000_000_000
MAX_HEADER = 16384
MAX_SOURCETABLE = 4 << 20  # bytes; large public casters send ~0.5 MB
ICY_OK = b"ICY 200 OK\r\n"  # NTRIP v1; some casters send header lines after it, most send data at once


class NtripError(SovError):
    """The caster refused the request or the stream broke."""


@dataclass(frozen=True)
class NtripConfig:
    """``ntrip:`` section of an ``nmea-serial`` device."""

    caster: str  # host name or address
    mountpoint: str
    port: int = 2101
    version: Literal[1, 2] = 2
    user: str = ""
    password: str = secret()  # never written to a log (redacted); password_env keeps it out of the rig file
    password_env: str = ""  # name of an environment variable holding the password
    send_gga: Literal["auto", "always", "never"] = "auto"  # auto: as the sourcetable says
    gga_interval_s: float = 10.0
    timeout_s: float = 10.0  # no corrections for this long: reconnect
    backoff_s: float = 1.0  # first retry delay, doubled up to backoff_max_s
    backoff_max_s: float = 60.0

    def __post_init__(self) -> None:
        if not self.caster:
            raise ValueError("caster: expected a host name or address")
        if not self.mountpoint or "/" in self.mountpoint or " " in self.mountpoint:
            raise ValueError(f"mountpoint {self.mountpoint!r}: expected a mountpoint name like 'RTCM3_MOUNT'")
        if not 1 <= self.port <= 65535:
            raise ValueError(f"port {self.port}: expected 1..65535")
        if not self.gga_interval_s > 0 or not self.timeout_s > 0:
            raise ValueError("gga_interval_s and timeout_s: expected positive seconds")
        if not 0 < self.backoff_s <= self.backoff_max_s:
            raise ValueError("backoff_s: expected 0 < backoff_s <= backoff_max_s")

    def secret(self) -> str:
        """The password (from ``password_env`` when set)."""
        if self.password_env:
            value = os.environ.get(self.password_env)
            if value is None:
                raise NtripError(f"environment variable {self.password_env} (ntrip.password_env) is not set")
            return value
        return self.password


def parse_sourcetable(text: str) -> dict[str, list[str]]:
    """``STR`` records of a sourcetable by mountpoint (fields after ``STR``)."""
    table = {}
    for line in text.splitlines():
        fields = line.split(";")
        if fields[0] == "STR" and len(fields) > 1:
            table[fields[1]] = fields[1:]
    return table


class ChunkedDecoder:
    """HTTP/1.1 chunked transfer decoding, bytes in, payload out (NTRIP v2 streams)."""

    def __init__(self) -> None:
        self._buf = b""
        self._left = 0  # payload bytes left in the current chunk
        self._crlf = False  # a chunk's closing CRLF is expected next
        self.done = False

    def feed(self, data: bytes) -> bytes:
        """Payload contained in ``data``."""
        buf, i, out = self._buf + data, 0, bytearray()
        while not self.done:
            if self._left:
                take = buf[i : i + self._left]
                out += take
                i += len(take)
                self._left -= len(take)
                if self._left:
                    break
                self._crlf = True
            if self._crlf:
                if len(buf) - i < 2:
                    break
                if buf[i : i + 2] != b"\r\n":
                    raise NtripError("corrupt chunked stream (missing CRLF after a chunk)")
                i += 2
                self._crlf = False
            end = buf.find(b"\r\n", i)
            if end < 0:
                if len(buf) - i > 64:
                    raise NtripError("corrupt chunked stream (chunk size line too long)")
                break
            try:
                size = int(buf[i:end].split(b";")[0].strip(), 16)
            except ValueError as exc:
                raise NtripError(f"corrupt chunked stream (chunk size {buf[i:end][:20]!r})") from exc
            i = end + 2
            if size == 0:
                self.done = True
            self._left = size
        self._buf = buf[i:]
        return bytes(out)


class _Session:
    """One :meth:`NtripClient.start` .. :meth:`NtripClient.stop`: its stop flag, its socket, the threads before it."""

    def __init__(self, before: list[threading.Thread]) -> None:
        self.stop = threading.Event()
        self.sock: socket.socket | None = None
        self.before = before  # earlier sessions' threads still running: this one connects after they end


class NtripClient:
    """Stream corrections from a caster into ``write`` until :meth:`stop`.

    One session at a time: a session that :meth:`stop` could not wait for (its thread blocked
    in a connect or in ``write``) keeps its own stop flag set, writes nothing more and
    closes its socket; a :meth:`start` meanwhile connects only once that thread has ended.
    """

    stop_timeout_s = 5.0

    def __init__(
        self,
        config: NtripConfig,
        *,
        write: Callable[[bytes], bool],
        gga: Callable[[], bytes | None],
        name: str = "ntrip",
    ) -> None:
        self.config = config
        self.write = write
        self.gga = gga
        self.name = name
        self.state = "idle"
        self.last_error = ""
        self.needs_gga: bool | None = {"always": True, "never": False}.get(config.send_gga)
        self.bytes = self.bytes_dropped = self.connects = self.errors = self.gga_sent = 0
        self.sourcetable_rejected = 0  # sourcetables longer than MAX_SOURCETABLE (not read further)
        self._window: deque[tuple[int, int]] = deque()
        self._lock = threading.Lock()  # the rate window; a session's socket against stop()
        self._session: _Session | None = None
        self._threads: list[threading.Thread] = []

    def start(self) -> None:
        """Connect in a background thread (after any earlier session's thread has ended)."""
        self._end_session()  # a start without a stop ends the running session too
        before = [t for t in self._threads if t.is_alive()]
        if before:
            log.warning("%s: an earlier NTRIP session is still ending; the new one connects after it", self.name)
        self._session = session = _Session(before)
        thread = threading.Thread(target=self._run, args=(session,), name=f"sov-{self.name}-ntrip", daemon=True)
        self._threads = [*before, thread]
        thread.start()

    def stop(self) -> None:
        """Disconnect and wait for the thread (``stop_timeout_s``)."""
        self._end_session()
        if self._threads:
            self._threads[-1].join(timeout=self.stop_timeout_s)
            if self._threads[-1].is_alive():
                log.warning("%s: NTRIP thread still running %.1f s after stop", self.name, self.stop_timeout_s)
        self.state = "stopped"

    def _end_session(self) -> None:
        session = self._session
        if session is None:
            return
        session.stop.set()
        with self._lock:
            if session.sock is not None:
                with contextlib.suppress(OSError):  # wakes a recv blocked on it
                    session.sock.shutdown(socket.SHUT_RDWR)

    def bytes_per_s(self) -> float:
        """Correction rate over the last 5 s."""
        cutoff = now_ns() - RATE_WINDOW_NS
        with self._lock:
            while self._window and self._window[0][0] < cutoff:
                self._window.popleft()
            total = sum(n for _, n in self._window)
        return total / (RATE_WINDOW_NS / 1e9)

    def stats(self) -> dict[str, float | int | str]:
        """Connection state and counters (prefixed ``ntrip_`` for diagnostics)."""
        return {
            "ntrip_state": self.state,
            "ntrip_bytes": self.bytes,
            "ntrip_bytes_per_s": round(self.bytes_per_s(), 1),
            "ntrip_connects": self.connects,
            "ntrip_reconnects": max(0, self.connects - 1),
            "ntrip_errors": self.errors,
            "ntrip_gga_sent": self.gga_sent,
            "ntrip_bytes_dropped": self.bytes_dropped,
            "ntrip_sourcetable_rejected": self.sourcetable_rejected,
            "ntrip_last_error": self.last_error,
        }

    # internals -----------------------------------------------------------------------

    def _run(self, session: _Session) -> None:
        for thread in session.before:
            self.state = "waiting"  # for the earlier session to end
            while thread.is_alive():
                if session.stop.wait(0.05):
                    return
        cfg = self.config
        delay = cfg.backoff_s
        while not session.stop.is_set():
            received = self.bytes
            try:
                if self.needs_gga is None:
                    wants = self._sourcetable_wants_gga(session)
                    if session.stop.is_set():
                        break
                    self.needs_gga = wants
                self._stream(session)
            except (NtripError, OSError) as exc:
                if session.stop.is_set():
                    break  # the socket was shut down by stop()
                self.errors += 1
                self.last_error = str(exc) or type(exc).__name__
                log.warning("%s: NTRIP %s:%d/%s: %s", self.name, cfg.caster, cfg.port, cfg.mountpoint, self.last_error)
            if session.stop.is_set():
                break
            if self.bytes > received:
                delay = cfg.backoff_s  # it worked for a while: start the backoff again
            self.state = "backoff"
            session.stop.wait(delay)
            delay = min(delay * 2, cfg.backoff_max_s)

    @contextlib.contextmanager
    def _connect(self, session: _Session) -> Iterator[socket.socket | None]:
        """The session's connection to the caster; None if the session was stopped meanwhile."""
        cfg = self.config
        self.state = "connecting"
        with socket.create_connection((cfg.caster, cfg.port), timeout=cfg.timeout_s) as sock:
            with self._lock:
                stopped = session.stop.is_set()  # during the connect: leave before a byte is sent
                if not stopped:
                    session.sock = sock  # stop() shuts it down
            try:
                yield None if stopped else sock
            finally:
                with self._lock:
                    session.sock = None

    def _request(self, path: str, gga: bytes | None) -> bytes:
        cfg = self.config
        lines = [f"GET /{path} HTTP/1.{1 if cfg.version == 2 else 0}", f"User-Agent: NTRIP sovkit/{__version__}"]
        if cfg.version == 2:
            lines += [f"Host: {cfg.caster}:{cfg.port}", "Ntrip-Version: Ntrip/2.0", "Connection: close"]
            if gga:
                lines.append(f"Ntrip-GGA: {gga.decode().strip()}")
        if cfg.user:
            token = base64.b64encode(f"{cfg.user}:{cfg.secret()}".encode()).decode()
            lines.append(f"Authorization: Basic {token}")
        data = ("\r\n".join(lines) + "\r\n\r\n").encode()
        if cfg.version == 1 and gga:
            data += gga  # v1 casters read the position right after the request
        return data

    def _read_head(self, sock: socket.socket) -> tuple[list[str], bytes]:
        """Status + header lines, and the bytes that followed them."""
        buf = b""
        while True:
            if buf.startswith(ICY_OK):
                rest = buf[len(ICY_OK) :]
                if rest.startswith(b"\r\n"):
                    return ["ICY 200 OK"], rest[2:]
                if rest and rest != b"\r" and not rest[:1].isalpha():
                    return ["ICY 200 OK"], rest  # corrections right after the status line
                if not rest:  # a caster that waits for the rover's GGA sends nothing more yet
                    more = self._recv_soon(sock)
                    if not more:
                        return ["ICY 200 OK"], b""
                    buf += more
                    continue
            end = buf.find(b"\r\n\r\n")
            if end >= 0:
                return buf[:end].decode("latin-1").split("\r\n"), buf[end + 4 :]
            if len(buf) > MAX_HEADER:
                raise NtripError("caster response header too long")
            data = sock.recv(4096)
            if not data:
                if buf.startswith(ICY_OK):
                    return ["ICY 200 OK"], b""
                raise NtripError(f"caster closed the connection before answering ({buf[:40]!r})")
            buf += data

    def _recv_soon(self, sock: socket.socket) -> bytes:
        """What arrives within 0.2 s (b"" if nothing)."""
        old = sock.gettimeout()
        sock.settimeout(0.2)
        try:
            return sock.recv(4096)
        except TimeoutError:
            return b""
        finally:
            sock.settimeout(old)

    def _sourcetable_wants_gga(self, session: _Session) -> bool:
        """The mountpoint's sourcetable ``nmea`` flag; True when the table cannot be read.

        At most ``MAX_SOURCETABLE`` bytes are read: a longer table (a peer that never ends
        it) is counted in ``sourcetable_rejected``, logged and treated as unreadable.
        """
        cfg = self.config
        try:
            with self._connect(session) as sock:
                if sock is None:
                    return True
                sock.sendall(self._request("", None))
                status, body = self._read_head(sock)
                table = bytearray(body)
                while b"ENDSOURCETABLE" not in table[-65600:] and (data := sock.recv(65536)):
                    table += data
                    if len(table) > MAX_SOURCETABLE:
                        self.sourcetable_rejected += 1
                        log.warning(
                            "%s: the sourcetable of %s is longer than %d bytes; not read further; sending GGA",
                            self.name, cfg.caster, MAX_SOURCETABLE,
                        )  # fmt: skip
                        return True
        except OSError as exc:
            if not session.stop.is_set():
                log.warning("%s: cannot read the sourcetable of %s: %s; sending GGA", self.name, cfg.caster, exc)
            return True
        text = table.decode("latin-1")
        if "chunked" in " ".join(status).lower():
            with contextlib.suppress(NtripError):
                text = ChunkedDecoder().feed(bytes(table)).decode("latin-1")
        entry = parse_sourcetable(text).get(cfg.mountpoint)
        if entry is None:
            log.warning("%s: %s is not in the sourcetable of %s; sending GGA", self.name, cfg.mountpoint, cfg.caster)
            return True
        return len(entry) > 10 and entry[10].strip() == "1"

    def _stream(self, session: _Session) -> None:
        cfg = self.config
        gga = self.gga() if self.needs_gga else None
        with self._connect(session) as sock:
            if sock is None:
                return
            sock.sendall(self._request(cfg.mountpoint, gga))
            status, body = self._read_head(sock)
            if session.stop.is_set():
                return
            chunked = self._check(status)
            self.connects += 1
            self.state = "streaming"
            last_gga = now_ns() if gga else None
            if gga:
                self.gga_sent += 1
            decoder = ChunkedDecoder() if chunked else None
            self._deliver(decoder.feed(body) if decoder else body, session)
            last_data = now_ns()
            sock.settimeout(0.25)
            while not session.stop.is_set():
                t = now_ns()
                if self.needs_gga and (last_gga is None or t - last_gga >= cfg.gga_interval_s * 1e9):
                    position = self.gga()
                    if position:
                        sock.sendall(position)
                        self.gga_sent += 1
                        last_gga = t
                try:
                    data = sock.recv(65536)
                except TimeoutError:
                    if now_ns() - last_data > cfg.timeout_s * 1e9:
                        raise NtripError(f"no corrections for {cfg.timeout_s:g} s") from None
                    continue
                if not data:
                    raise NtripError("caster closed the connection")
                last_data = now_ns()
                self._deliver(decoder.feed(data) if decoder else data, session)
                if decoder is not None and decoder.done:
                    raise NtripError("caster ended the stream")

    def _check(self, status: list[str]) -> bool:
        """Raise unless the response starts a correction stream; True if it is chunked."""
        line = status[0]
        headers = {k.strip().lower(): v.strip() for k, _, v in (h.partition(":") for h in status[1:])}
        parts = line.split(" ", 2)
        code = parts[1] if len(parts) > 1 else ""
        if line.startswith("SOURCETABLE") or headers.get("content-type", "") == "gnss/sourcetable":
            raise NtripError(f"mountpoint {self.config.mountpoint!r} not found (the caster sent its sourcetable)")
        if code == "401":
            raise NtripError("401 Unauthorized: check ntrip.user and the password")
        if code != "200" or not (line.startswith("ICY") or line.startswith("HTTP/")):
            raise NtripError(f"caster answered {line!r}")
        return "chunked" in headers.get("transfer-encoding", "").lower()

    def _deliver(self, payload: bytes, session: _Session) -> None:
        if not payload or session.stop.is_set():
            return  # a stopped session writes nothing more
        n = len(payload)
        self.bytes += n
        with self._lock:
            self._window.append((now_ns(), n))
        if not self.write(payload):
            self.bytes_dropped += n
