"""RTK GNSS receiver over serial (NMEA 0183): rig config and the thin transport driver.

The driver opens the port with :class:`SerialLink` (reconnect with backoff after an
unplug), sends the configured init commands at start and after every reconnect, feeds
everything it reads to :class:`NmeaProtocol`, and, with an ``ntrip`` section, runs an
:class:`NtripClient` whose RTCM3 corrections are written to the same port.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Literal

import serial
from pynmeagps.nmeahelpers import calc_checksum

from sovkit.drivers.base import ThreadedDriver
from sovkit.drivers.gnss_messages import UereConfig
from sovkit.drivers.nmea_protocol import NmeaProtocol
from sovkit.drivers.ntrip import NtripClient, NtripConfig
from sovkit.drivers.serial_link import SerialLink
from sovkit.record import TopicSpec
from sovkit.timebase import now_ns

MIN_BAUD, MAX_BAUD = 9600, 921600
HOUSEKEEPING_S = 0.1


def encode_command(command: str) -> bytes:
    """Bytes of one init command.

    ``hex:B5620806...`` is sent as binary (e.g. UBX); ``$PCAS02,50`` gets its ``*hh``
    checksum and CR LF appended (kept if already there); anything else is sent as an ASCII
    line with CR LF (e.g. Unicore ``GPGGA COM1 0.05``).
    """
    if command.startswith("hex:"):
        try:
            return bytes.fromhex(command[4:])
        except ValueError as exc:
            raise ValueError(f"init command {command!r}: not hex bytes after 'hex:'") from exc
    if not command.isascii() or any(c in command for c in "\r\n"):
        raise ValueError(f"init command {command!r}: expected one line of ASCII text")
    if command.startswith("$") and "*" not in command:
        command = f"{command}*{calc_checksum(command[1:])}"
    return command.encode() + b"\r\n"


@dataclass(frozen=True)
class NmeaSerialConfig:
    """``kind: nmea-serial`` in a rig file."""

    kind: Literal["nmea-serial"]
    port: str  # anything serial_for_url accepts
    baud: int = 115200
    init_commands: list[str] = field(default_factory=list)  # sent at start and after each reconnect
    init_delay_s: float = 0.05  # pause after each init command
    frame_id: str = "gnss"
    topic_prefix: str = "/gnss"
    hold_seconds: float = 1.0  # delay before stamping, so the clock model has settled
    epoch_end: Literal["", "GGA", "RMC", "GNS", "GLL", "GST", "ZDA"] = ""  # last sentence of the cycle
    epoch_timeout_s: float = 2.0  # silence after which the open epoch is complete
    output_latency_ms: float = 0.0  # known receiver output delay, subtracted from the stamps
    week_rollover: bool = True  # repair dates 1024 weeks early (checked against the host clock)
    uere: UereConfig = field(default_factory=UereConfig)
    speed_std_mps: float | None = None  # velocity 1-sigma for /gnss/velocity (NMEA has none)
    log_raw: bool = True  # also log every chunk as read to <prefix>/raw
    ntrip: NtripConfig | None = None

    def __post_init__(self) -> None:
        if not MIN_BAUD <= self.baud <= MAX_BAUD:
            raise ValueError(f"baud {self.baud}: expected {MIN_BAUD}..{MAX_BAUD}")
        if not self.frame_id or not self.frame_id.replace("_", "").isalnum():
            raise ValueError(f"frame_id {self.frame_id!r}: use a short name such as gnss")
        if not self.topic_prefix.startswith("/") or self.topic_prefix.endswith("/"):
            raise ValueError(f"topic_prefix {self.topic_prefix!r}: expected a topic such as /gnss")
        if not 0 <= self.hold_seconds <= 10 or not 0 <= self.init_delay_s <= 5:
            raise ValueError("hold_seconds (0..10) or init_delay_s (0..5) out of range")
        if not 0.05 <= self.epoch_timeout_s <= 60:
            raise ValueError(f"epoch_timeout_s {self.epoch_timeout_s}: expected 0.05..60 s")
        if self.speed_std_mps is not None and not self.speed_std_mps > 0:
            raise ValueError(f"speed_std_mps {self.speed_std_mps}: expected a positive number or null")
        for command in self.init_commands:
            encode_command(command)


class NmeaSerialDriver(ThreadedDriver):
    """Reads an NMEA receiver through ``serial_for_url`` and feeds :class:`NmeaProtocol`."""

    def __init__(self, name: str, config: NmeaSerialConfig) -> None:
        super().__init__(name)
        self.config = config
        self.protocol = NmeaProtocol(config)
        self.link = SerialLink(config.port, config.baud, name=name)
        self.commands = [encode_command(c) for c in config.init_commands]
        self.commands_sent = 0
        self._commands_for = -1  # link.reconnects when the init commands were last sent
        self._lock = threading.Lock()  # protocol state and the order of emitted records
        self._write_lock = threading.Lock()  # commands and corrections do not interleave
        self.ntrip = (
            NtripClient(config.ntrip, write=self.write_port, gga=self._gga, name=name) if config.ntrip else None
        )

    def describe(self) -> list[TopicSpec]:
        """See :meth:`NmeaProtocol.describe`."""
        return self.protocol.describe()

    def open(self) -> None:
        """Open the port (DeviceError if it is missing) and send the init commands."""
        self.link.open()
        self._send_init()

    def write_port(self, data: bytes) -> bool:
        """Write to the receiver (corrections, commands); False while unplugged."""
        with self._write_lock:
            port = self.link.port
            if port is None:
                return False
            try:
                port.write(data)
            except (serial.SerialException, OSError):
                return False
            return True

    def run(self, stop: threading.Event) -> None:
        """Read, decode, emit; reconnect on unplug; NTRIP alongside; flush at the end."""
        timer = threading.Thread(target=self._housekeeping, args=(stop,), name=f"sov-{self.name}-timer", daemon=True)
        timer.start()
        if self.ntrip is not None:
            self.ntrip.start()
        try:
            self.link.run(self._on_data, stop)
        finally:
            if self.ntrip is not None:
                self.ntrip.stop()
            timer.join(timeout=2.0)
            with self._lock:
                self.emit(self.protocol.flush(now_ns()))
            self.link.close()

    def stats(self) -> dict[str, float | int | str]:
        """Protocol, link and NTRIP counters."""
        with self._lock:
            out = self.protocol.stats()
        out.update(
            disconnects=self.link.disconnects,
            reconnects=self.link.reconnects,
            bytes=self.link.bytes_read,
            offline_s=round(self.link.offline_ns / 1e9, 3),
            commands_sent=self.commands_sent,
        )
        if self.ntrip is not None:
            out.update(self.ntrip.stats())
        if self.failure:
            out["failure"] = self.failure
        return out

    # internals -----------------------------------------------------------------------

    def _on_data(self, data: bytes, host_ns: int) -> None:
        with self._lock:
            self.emit(self.protocol.feed(data, host_ns))

    def _gga(self) -> bytes | None:
        return self.protocol.last_gga

    def _send_init(self) -> None:
        self._commands_for = self.link.reconnects
        for command in self.commands:
            if self.write_port(command):
                self.commands_sent += 1
            if self.config.init_delay_s:
                self._stop.wait(self.config.init_delay_s)

    def _housekeeping(self, stop: threading.Event) -> None:
        """Resend init commands after a reconnect; close epochs on silence; release held ones."""
        while not stop.wait(HOUSEKEEPING_S):
            if self.commands and self.link.port is not None and self.link.reconnects != self._commands_for:
                self._send_init()
            with self._lock:
                self.emit(self.protocol.poll(now_ns()))
