"""NTRIP v1/v2 against a local caster on 127.0.0.1 started by the test."""

from __future__ import annotations

import base64
import random
import socket
import socketserver
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pynmeagps import NMEAReader

from sovkit.acquisition.config import parse_rig
from sovkit.acquisition.reader import LogReader
from sovkit.acquisition.recorder import Recorder
from sovkit.drivers.gnss.ntrip import ChunkedDecoder, NtripClient, NtripConfig, NtripError, parse_sourcetable
from sovkit.schemas.registry import decoder
from sovkit.sim.fakes.gnss import FakeGnss
from sovkit.sim.world.nmea import GnssEpoch, epoch_sentences

MOUNT = "SOVTEST"
GGA = epoch_sentences(GnssEpoch(1_797_000_000_000_000_000, 31.2, 121.4, 10.0, 0.0, 0.0, 1), sentences=("GGA",))


def crc24q(data: bytes) -> int:
    crc = 0
    for byte in data:
        crc ^= byte << 16
        for _ in range(8):
            crc <<= 1
            if crc & 0x1000000:
                crc ^= 0x1864CFB
    return crc & 0xFFFFFF


def rtcm_frame(rng: random.Random) -> bytes:
    """A well-formed RTCM3 frame (message 1005 header, random body, CRC-24Q)."""
    body = bytes([0x3E, 0xD0]) + bytes(rng.randrange(256) for _ in range(rng.randint(17, 120)))
    head = bytes([0xD3, len(body) >> 8, len(body) & 0xFF]) + body
    return head + crc24q(head).to_bytes(3, "big")


def chunked(data: bytes) -> bytes:
    return f"{len(data):X}\r\n".encode() + data + b"\r\n"


class Caster(socketserver.ThreadingTCPServer):
    """A small NTRIP caster: sourcetable, Basic auth, v1 (ICY) and v2 (chunked) streams, GGA log."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(
        self,
        *,
        nmea: int = 1,
        password: str = "secret",  # noqa: S107 - the local test caster's password
        frames: int = 30,
        drop_after: int | None = None,
    ) -> None:
        super().__init__(("127.0.0.1", 0), CasterHandler)
        rng = random.Random(7)
        self.frames = [rtcm_frame(rng) for _ in range(frames)]
        self.nmea, self.password, self.drop_after = nmea, password, drop_after
        self.sent = bytearray()
        self.next_frame = 0
        self.requests: list[tuple[str, dict[str, str]]] = []
        self.ggas: list[bytes] = []
        self.lock = threading.Lock()

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def sourcetable(self) -> bytes:
        rows = [
            f"STR;{MOUNT};Test;RTCM 3.2;1005(10);2;GPS+GLO;SOV;CHN;31.20;121.40;{self.nmea};0;sov;none;B;N;9600;",
            "STR;OTHER;x;RTCM 3.2;;2;GPS;SOV;CHN;0;0;0;0;sov;none;B;N;9600;",
        ]
        return ("\r\n".join(rows) + "\r\nENDSOURCETABLE\r\n").encode()


class CasterHandler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        server: Caster = self.server  # type: ignore[assignment]
        sock: socket.socket = self.request
        sock.settimeout(0.05)
        buf = b""
        while b"\r\n\r\n" not in buf:
            try:
                data = sock.recv(4096)
            except TimeoutError:
                continue
            if not data:
                return
            buf += data
        head, _, rest = buf.partition(b"\r\n\r\n")
        lines = head.decode().split("\r\n")
        path = lines[0].split()[1]
        headers = {k.strip().lower(): v.strip() for k, _, v in (ln.partition(":") for ln in lines[1:])}
        server.requests.append((lines[0], headers))
        v2 = headers.get("ntrip-version") == "Ntrip/2.0"
        if path == "/" or path != f"/{MOUNT}":
            table = server.sourcetable()
            if v2:
                sock.sendall(
                    b"HTTP/1.1 200 OK\r\nNtrip-Version: Ntrip/2.0\r\nContent-Type: gnss/sourcetable\r\n"
                    b"Content-Length: %d\r\n\r\n" % len(table) + table
                )
            else:
                sock.sendall(b"SOURCETABLE 200 OK\r\nContent-Type: text/plain\r\n\r\n" + table)
            return
        token = base64.b64encode(f"rover:{server.password}".encode()).decode()
        if headers.get("authorization") != f"Basic {token}":
            sock.sendall(b'HTTP/1.1 401 Unauthorized\r\nWWW-Authenticate: Basic realm="/SOVTEST"\r\n\r\n')
            return
        gga = headers.get("ntrip-gga", "").encode()
        if gga:
            server.ggas.append(gga)
        sock.sendall(
            b"HTTP/1.1 200 OK\r\nNtrip-Version: Ntrip/2.0\r\nContent-Type: gnss/data\r\n"
            b"Transfer-Encoding: chunked\r\n\r\n"
            if v2
            else b"ICY 200 OK\r\n"
        )
        pending = rest
        sent_here = 0
        while True:
            try:
                data = sock.recv(4096)
                if not data:
                    return
                pending += data
            except TimeoutError:
                pass
            while b"\r\n" in pending:
                line, _, pending = pending.partition(b"\r\n")
                if line.startswith(b"$") and line[3:6] == b"GGA":
                    server.ggas.append(line)
            if server.nmea and not server.ggas:
                continue  # a VRS caster waits for the rover's position
            with server.lock:
                if server.next_frame >= len(server.frames):
                    continue
                if server.drop_after is not None and sent_here >= server.drop_after:
                    server.drop_after = None  # drop once
                    return
                frame = server.frames[server.next_frame]
                server.next_frame += 1
                server.sent += frame
                sent_here += 1
            sock.sendall(chunked(frame) if v2 else frame)


@pytest.fixture
def caster_factory() -> Iterator[Any]:
    servers: list[Caster] = []

    def start(**kw: Any) -> Caster:
        server = Caster(**kw)
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
        servers.append(server)
        return server

    yield start
    for s in servers:
        s.shutdown()
        s.server_close()


def ntrip_section(caster: Caster, **kw: Any) -> dict[str, Any]:
    return {
        "caster": "127.0.0.1",
        "port": caster.port,
        "mountpoint": MOUNT,
        "user": "rover",
        "password_env": "SOV_TEST_NTRIP_PASSWORD",
        "backoff_s": 0.1,
        "gga_interval_s": 0.5,
        "timeout_s": 1.0,
        **kw,
    }


def run_client(config: NtripConfig, seconds: float, gga: bytes | None = GGA) -> tuple[NtripClient, bytes]:
    received = bytearray()

    def write(data: bytes) -> bool:
        received.extend(data)
        return True

    client = NtripClient(config, write=write, gga=lambda: gga)
    client.start()
    time.sleep(seconds)
    client.stop()
    return client, bytes(received)


@pytest.mark.realtime
def test_v2_through_the_driver_corrections_reach_the_receiver_and_gga_goes_back(
    caster_factory: Any, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SOV_TEST_NTRIP_PASSWORD", "secret")
    caster = caster_factory(frames=25, drop_after=8)
    fake = FakeGnss(tmp_path / "gnss", rate=10.0, need_corrections=True)
    rig = {
        "rig": "ntrip",
        "output": {"flush_seconds": 0.5},
        "devices": {
            "gnss": {"kind": "nmea-serial", "port": str(fake.pty.link), "ntrip": ntrip_section(caster, timeout_s=10.0)}
        },
    }
    reports: list[Any] = []
    thread = threading.Thread(target=lambda: reports.append(fake.run(4.0)))
    thread.start()
    while not fake.pty.link.exists():
        time.sleep(0.002)
    recorder = Recorder(parse_rig(rig), tmp_path / "ntrip.mcap")
    results: list[Any] = []
    rec = threading.Thread(target=lambda: results.append(recorder.run()))
    rec.start()
    thread.join(30)
    stats = recorder.drivers[0].stats()
    recorder.request_stop("test")
    rec.join(20)
    report = reports[0]

    # every correction byte the caster sent, over both connections, reached the receiver's port in order
    assert caster.next_frame == 25 and bytes.fromhex(report.host_data_hex) == bytes(caster.sent)
    assert stats["ntrip_bytes"] == len(caster.sent) and stats["ntrip_bytes_dropped"] == 0
    assert stats["ntrip_connects"] == 2 and stats["ntrip_reconnects"] == 1
    assert "caster closed the connection" in str(stats["ntrip_last_error"])
    # the sourcetable was read first and said nmea=1: the receiver's own GGA went back
    assert caster.requests[0][0] == "GET / HTTP/1.1" and caster.requests[1][1]["ntrip-version"] == "Ntrip/2.0"
    sent_lats = {round(e["lat"], 7) for e in report.epochs if e["delivered"]}
    assert len(caster.ggas) >= 3
    for gga in caster.ggas:
        msg = NMEAReader.parse(gga.strip() + b"\r\n")
        assert msg.msgID == "GGA" and msg.quality > 0 and round(msg.lat, 7) in sent_lats
    # the fake reports RTK only while corrections arrive: GPS first, RTK fixed once they flow
    log = tmp_path / "ntrip.mcap"
    quals = [decoder("sov_msgs/msg/GnssQuality")(m.data) for _, m in LogReader(log).messages(["/gnss/quality"])]
    assert quals[0].quality == 1 and 4 in {q.quality for q in quals}
    rtk = [q for q in quals if q.quality == 4]
    ages = [q.age_of_corrections_s for q in rtk]
    assert min(ages) < 0.5 and all(a >= 0 for a in ages)  # the age of the last correction the receiver got
    diags = [
        decoder("diagnostic_msgs/msg/DiagnosticArray")(m.data)
        for _, m in LogReader(tmp_path / "ntrip.mcap").messages(["/diagnostics"])
    ]
    rates = [float(v.value) for d in diags for s in d.status for v in s.values if v.key == "ntrip_bytes_per_s"]
    states = {v.value for d in diags for s in d.status for v in s.values if v.key == "ntrip_state"}
    assert max(rates) > 0 and "streaming" in states


@pytest.mark.realtime
def test_v1_icy_stream_reconnects_with_backoff(caster_factory: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOV_TEST_NTRIP_PASSWORD", "secret")
    caster = caster_factory(frames=12, drop_after=4)
    client, received = run_client(parse_cfg(ntrip_section(caster, version=1)), 2.0)
    assert received == bytes(caster.sent) and caster.next_frame == 12
    assert client.connects >= 2 and client.gga_sent >= 2  # the drop, and maybe the silence after the last frame
    assert caster.requests[1][0] == f"GET /{MOUNT} HTTP/1.0" and "ntrip-version" not in caster.requests[1][1]
    assert caster.ggas[0] == GGA.strip()  # v1: the GGA follows the request


@pytest.mark.realtime
def test_a_silent_caster_is_left_and_reconnected(caster_factory: Any, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOV_TEST_NTRIP_PASSWORD", "secret")
    caster = caster_factory(frames=3)
    client, received = run_client(parse_cfg(ntrip_section(caster, timeout_s=0.3)), 1.2)
    assert received == bytes(caster.sent) and client.connects >= 2
    assert client.last_error == "no corrections for 0.3 s"


def test_wrong_password_unknown_mountpoint_and_no_gga_wanted(
    caster_factory: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("SOV_TEST_NTRIP_PASSWORD", "wrong")
    caster = caster_factory()
    client, received = run_client(parse_cfg(ntrip_section(caster)), 0.8)
    assert received == b"" and client.errors >= 3 and "401 Unauthorized" in client.last_error  # retried with backoff
    monkeypatch.setenv("SOV_TEST_NTRIP_PASSWORD", "secret")
    client, _ = run_client(parse_cfg(ntrip_section(caster, mountpoint="NOPE")), 0.5)
    assert "'NOPE' not found" in client.last_error and client.connects == 0
    quiet = caster_factory(nmea=0, frames=5)
    client, received = run_client(parse_cfg(ntrip_section(quiet)), 0.8)
    assert received == bytes(quiet.sent) and len(received) > 0
    assert client.gga_sent == 0 and quiet.ggas == []  # the sourcetable says nmea=0
    monkeypatch.delenv("SOV_TEST_NTRIP_PASSWORD")
    client, _ = run_client(parse_cfg(ntrip_section(quiet)), 0.3)
    assert "SOV_TEST_NTRIP_PASSWORD" in client.last_error


@pytest.mark.realtime
def test_unreachable_caster_is_retried_with_growing_delays() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once closed
    cfg = parse_cfg(
        {
            "caster": "127.0.0.1",
            "port": port,
            "mountpoint": MOUNT,
            "send_gga": "never",
            "backoff_s": 0.05,
            "backoff_max_s": 0.4,
        }
    )
    client, _ = run_client(cfg, 1.0)
    assert 4 <= client.errors <= 8 and client.connects == 0  # 0.05, 0.1, 0.2, 0.4, 0.4 ...
    assert client.stats()["ntrip_state"] == "stopped"


def parse_cfg(section: dict[str, Any]) -> NtripConfig:
    rig = parse_rig({"rig": "r", "devices": {"g": {"kind": "nmea-serial", "port": "loop://", "ntrip": section}}})
    cfg = rig.devices["g"].ntrip
    assert isinstance(cfg, NtripConfig)
    return cfg


def test_sourcetable_and_config_validation() -> None:
    table = parse_sourcetable("STR;M1;a;RTCM 3.2;;2;GPS;N;DEU;50;8;1;0;g;none;B;N;0;\r\nCAS;x\r\nENDSOURCETABLE\r\n")
    assert table["M1"][0] == "M1" and table["M1"][10] == "1" and len(table["M1"]) == 18 and "CAS" not in table
    from sovkit.errors import ConfigError

    with pytest.raises(ConfigError, match="mountpoint 'a/b'"):
        parse_cfg({"caster": "h", "mountpoint": "a/b"})
    with pytest.raises(ConfigError, match=r"ntrip\.send_gga: expected one of 'auto', 'always', 'never'"):
        parse_cfg({"caster": "h", "mountpoint": "M", "send_gga": "yes"})
    with pytest.raises(NtripError, match="chunk size"):
        ChunkedDecoder().feed(b"zz\r\n")


@settings(max_examples=200, deadline=None)
@given(payloads=st.lists(st.binary(min_size=1, max_size=300), max_size=12), cuts=st.lists(st.integers(0, 5000)))
def test_chunked_decoder_gives_the_payload_for_any_split(payloads: list[bytes], cuts: list[int]) -> None:
    stream = b"".join(chunked(p) for p in payloads) + b"0\r\n\r\n"
    points = sorted({c % (len(stream) + 1) for c in cuts})
    decoder_ = ChunkedDecoder()
    out = b"".join(decoder_.feed(stream[a:b]) for a, b in zip([0, *points], [*points, len(stream)], strict=True))
    assert out == b"".join(payloads) and decoder_.done


class SessionCaster(socketserver.ThreadingTCPServer):
    """A v1 caster that numbers its sessions and streams 4-byte frames (0xD3, session, index) every 20 ms.

    ``overlaps`` lists the sessions whose request came while an earlier session's connection
    was still open at the caster (two sessions at once).
    """

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self) -> None:
        super().__init__(("127.0.0.1", 0), SessionHandler)
        self.lock = threading.Lock()
        self.sessions = 0
        self.open: dict[int, socket.socket] = {}
        self.overlaps: list[int] = []

    @property
    def port(self) -> int:
        return int(self.server_address[1])

    def still_open(self) -> list[int]:
        out = []
        for n, sock in self.open.items():
            try:
                if sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT):
                    out.append(n)
            except BlockingIOError:
                out.append(n)  # nothing to read and no end of file: the client still holds it
            except OSError:
                pass
        return out


def read_request(sock: socket.socket) -> bytes | None:
    """The client's request up to its blank line (None if it hung up first)."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        data = sock.recv(4096)
        if not data:
            return None
        buf += data
    return buf


class SessionHandler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        server: SessionCaster = self.server  # type: ignore[assignment]
        sock: socket.socket = self.request
        buf = read_request(sock)
        if buf is None:
            return
        with server.lock:
            server.sessions += 1
            n = server.sessions
            if server.still_open():
                server.overlaps.append(n)
            server.open[n] = sock
        try:
            sock.sendall(b"ICY 200 OK\r\n")
            for index in range(10_000):
                sock.sendall(bytes([0xD3, n]) + index.to_bytes(2, "big"))
                time.sleep(0.02)
        except OSError:
            pass
        finally:
            with server.lock:
                del server.open[n]


@pytest.mark.realtime
def test_start_while_the_stopped_session_is_still_alive_opens_no_second_session() -> None:
    """Issue 30 item 7: a stop that timed out, then start(): two caster sessions whose bytes interleave."""
    caster = SessionCaster()
    threading.Thread(target=caster.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    received = bytearray()
    blocked, release = threading.Event(), threading.Event()

    def write(data: bytes) -> bool:  # the receiver's port stalls on the first corrections
        if not blocked.is_set():
            blocked.set()
            assert release.wait(60)
        received.extend(data)
        return True

    cfg = NtripConfig(caster="127.0.0.1", port=caster.port, mountpoint=MOUNT, version=1, send_gga="never",
                      timeout_s=10.0, backoff_s=0.05)  # fmt: skip
    client = NtripClient(cfg, write=write, gga=lambda: None)
    client.stop_timeout_s = 0.5
    try:
        client.start()
        assert blocked.wait(20), "no corrections arrived"
        client.stop()  # times out: the session's thread is inside write()
        client.start()  # while that thread is alive
        release.set()
        deadline = time.monotonic() + 30
        while sum(1 for i in range(0, len(received) - 3, 4) if received[i + 1] != 1) < 20:
            assert time.monotonic() < deadline, f"session 2 sent nothing in 30 s ({len(received)} bytes)"
            time.sleep(0.02)
        client.stop()
    finally:
        release.set()
        client.stop()
        caster.shutdown()
        caster.server_close()
    assert caster.overlaps == [], f"sessions {caster.overlaps} were opened while an earlier one was open"
    frames = [(received[i], received[i + 1], int.from_bytes(received[i + 2 : i + 4], "big"))
              for i in range(0, len(received) - len(received) % 4, 4)]  # fmt: skip
    assert {f[0] for f in frames} == {0xD3} and len(received) % 4 == 0, "frames of two sessions interleaved"
    order = [(s, i) for _, s, i in frames]
    assert order == sorted(order), "a frame of the stopped session came after the new session's"
    for session in {s for s, _ in order}:
        assert [i for s, i in order if s == session] == list(range(sum(1 for s, _ in order if s == session)))


class EndlessTableCaster(socketserver.ThreadingTCPServer):
    """Answers the sourcetable request with STR lines and never ENDSOURCETABLE (up to ``cap`` bytes, then silence)."""

    daemon_threads = True
    allow_reuse_address = True

    def __init__(self, cap: int) -> None:
        super().__init__(("127.0.0.1", 0), EndlessTableHandler)
        self.cap = cap
        self.table_sent = 0  # sourcetable bytes sent when the client hung up
        self.table_closed = threading.Event()
        self.mount_requests = 0

    @property
    def port(self) -> int:
        return int(self.server_address[1])


class EndlessTableHandler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        server: EndlessTableCaster = self.server  # type: ignore[assignment]
        sock: socket.socket = self.request
        buf = read_request(sock)
        if buf is None:
            return
        if not buf.startswith(b"GET / "):
            server.mount_requests += 1
            sock.sendall(b"ICY 200 OK\r\n")
            while sock.recv(4096):
                pass
            return
        block = b"".join(b"STR;M%05d;x;RTCM 3.2;;2;GPS;SOV;CHN;0;0;1;0;sov;none;B;N;0;\r\n" % i for i in range(1000))
        sent = 0
        try:
            sock.sendall(b"SOURCETABLE 200 OK\r\nContent-Type: text/plain\r\n\r\n")
            while sent < server.cap:
                sock.sendall(block)
                sent += len(block)
            while sock.recv(4096):
                pass
        except OSError:
            pass
        finally:
            server.table_sent = sent
            server.table_closed.set()


@pytest.mark.realtime
def test_an_endless_sourcetable_is_cut_off_counted_and_logged(caplog: pytest.LogCaptureFixture) -> None:
    """Issue 30 item 12: the sourcetable was read until ENDSOURCETABLE, however long."""
    caster = EndlessTableCaster(cap=24 << 20)
    threading.Thread(target=caster.serve_forever, kwargs={"poll_interval": 0.05}, daemon=True).start()
    cfg = NtripConfig(caster="127.0.0.1", port=caster.port, mountpoint=MOUNT, timeout_s=2.0, backoff_s=0.05)
    client = NtripClient(cfg, write=lambda _: True, gga=lambda: GGA)
    try:
        client.start()
        assert caster.table_closed.wait(60), "the client never hung up on the sourcetable"
        deadline = time.monotonic() + 30
        while not caster.mount_requests:
            assert time.monotonic() < deadline, "no mountpoint request after the sourcetable"
            time.sleep(0.02)
    finally:
        client.stop()
        caster.shutdown()
        caster.server_close()
    assert caster.table_sent < 12 << 20, f"{caster.table_sent} bytes of sourcetable were read"
    assert client.stats().get("ntrip_sourcetable_rejected") == 1
    assert client.needs_gga is True  # as for a table that cannot be read
    assert any("sourcetable" in r.getMessage() and "longer than" in r.getMessage() for r in caplog.records)
