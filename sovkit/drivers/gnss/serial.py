"""RTK GNSS receiver over serial (NMEA 0183): the thin transport driver (its config: :mod:`.config`).

The driver opens the port with :class:`SerialLink` (reconnect with backoff after an
unplug), sends the configured init commands at start and after every reconnect, feeds
everything it reads to :class:`NmeaProtocol`, and, with an ``ntrip`` section, runs an
:class:`NtripClient` whose RTCM3 corrections are written to the same port.
"""

from __future__ import annotations

import threading

import serial

from sovkit.drivers.base import ThreadedDriver
from sovkit.drivers.gnss.config import NmeaSerialConfig, encode_command
from sovkit.drivers.gnss.nmea import NmeaProtocol
from sovkit.drivers.gnss.ntrip import NtripClient
from sovkit.drivers.links.serial import SerialLink
from sovkit.record import TopicSpec
from sovkit.timebase import now_ns

HOUSEKEEPING_S = 0.1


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
        """Read, decode, emit; reconnect on unplug; NTRIP alongside; flush at the end.

        The housekeeping thread belongs to this call: it ends when ``run`` does, by a stop or
        by a crash (the supervisor's next ``run`` starts a fresh one).
        """
        done = threading.Event()  # this run is over (``stop`` is set only at the end of the recording)
        timer = threading.Thread(
            target=self._housekeeping, args=(stop, done), name=f"sov-{self.name}-timer", daemon=True
        )
        timer.start()
        if self.ntrip is not None:
            self.ntrip.start()
        try:
            self.link.run(self._on_data, stop)
        finally:
            done.set()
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
        out.update(self.link.link_stats(bytes=self.link.bytes_read), commands_sent=self.commands_sent)
        if self.ntrip is not None:
            out.update(self.ntrip.stats())
        out.update(self.supervision_stats())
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

    def _housekeeping(self, stop: threading.Event, done: threading.Event) -> None:
        """Resend init commands after a reconnect; close epochs on silence; release held ones (until ``done``)."""
        while not done.wait(HOUSEKEEPING_S) and not stop.is_set():
            if self.commands and self.link.port is not None and self.link.reconnects != self._commands_for:
                self._send_init()
            with self._lock:
                self.emit(self.protocol.poll(now_ns()))
