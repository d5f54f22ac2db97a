"""``kind: nmea-serial`` rig config and its init commands (shared by the protocol and the serial driver)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

from pynmeagps.nmeahelpers import calc_checksum

from sovkit.drivers.gnss.messages import UereConfig
from sovkit.drivers.gnss.ntrip import NtripConfig

MIN_BAUD, MAX_BAUD = 9600, 921600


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
