"""``sov record``'s live status: a rich table refreshed once a second, or plain lines.

Per topic: rate against the rig's expected rate, messages, drops; per device: CRC/checksum
errors, gaps, reconnects, clock drift and offset (receive time minus stamp of the newest frame:
how far above the clock model's floor the link delivers now); GNSS fix
quality, satellites and age of corrections (from the last ``*/quality`` record, taken by a
recorder listener); disk free and minutes left; file size and part; the current labels.
When stderr is not a terminal (journald, CI) one plain line per second instead.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Sequence
from typing import IO, Any

from sovkit.acquisition.config import RigConfig
from sovkit.acquisition.recorder import Status
from sovkit.record import Record
from sovkit.schemas.registry import decoder

QUALITY_NAMES = {0: "invalid", 1: "gps", 2: "dgps", 4: "rtk-fixed", 5: "rtk-float", 6: "dead-reck"}


def expected_rates(rig: RigConfig) -> dict[str, float]:
    """Topic -> the rate the rig says it should have (Hz)."""
    out: dict[str, float] = {}
    for name, c in rig.devices.items():
        kind = c.kind
        if kind.startswith("tire"):
            out[f"/tire/{c.wheel}/accel"] = float(c.rate)
        elif kind == "camera":
            out[f"/camera/{name}/image/compressed"] = float(c.fps)
        elif kind == "nmea-serial" and getattr(c, "rate", None):
            out[f"{getattr(c, 'topic_prefix', '/gnss')}/fix"] = float(c.rate)
    return out


class GnssWatch:
    """A recorder listener keeping the last ``*/quality`` payload (decoded only when shown)."""

    def __init__(self) -> None:
        self.last: bytes | None = None

    def __call__(self, batch: Sequence[Record]) -> None:
        for r in batch:
            if r.topic.endswith("/quality"):
                self.last = r.data

    def text(self) -> str:
        """Fix quality, satellites, age of corrections."""
        if self.last is None:
            return "gnss: no epoch yet"
        q = decoder("sov_msgs/msg/GnssQuality")(self.last)
        age = q.age_of_corrections_s
        age_s = f"{age:.1f} s" if not math.isnan(age) else "-"
        return f"gnss: {QUALITY_NAMES.get(q.quality, str(q.quality))}, {q.satellites} sats, corrections {age_s}"


class StatusView:
    """``update(status)`` once a second; ``close()`` at the end."""

    def __init__(self, rig: RigConfig, *, stream: IO[str] | None = None, live: bool | None = None) -> None:
        self.stream = stream or sys.stderr
        self.expected = expected_rates(rig)
        self.gnss = GnssWatch()
        self._prev: tuple[float, dict[str, int]] | None = None
        self.rates: dict[str, float] = {}
        self.notes: list[str] = []  # label changes and other one-off lines
        self._live: Any = None
        use_live = self.stream.isatty() if live is None else live
        if use_live:
            try:
                from rich.console import Console
                from rich.live import Live
            except ImportError:  # the `record` extra is not installed: plain lines
                use_live = False
            else:
                self._live = Live(console=Console(file=self.stream), refresh_per_second=2, transient=False)
                self._live.start()

    def note(self, line: str) -> None:
        """A one-off message (label change, warning)."""
        self.notes = [*self.notes[-4:], line]
        if self._live is None:
            print(line, file=self.stream, flush=True)

    def update(self, s: Status) -> None:
        """Recompute rates and redraw."""
        if self._prev is not None:
            t0, c0 = self._prev
            dt = max(s.elapsed_s - t0, 1e-6)
            self.rates = {t: (n - c0.get(t, 0)) / dt for t, n in s.topics.items()}
        self._prev = (s.elapsed_s, dict(s.topics))
        if self._live is not None:
            self._live.update(self.table(s))
        else:
            print(self.line(s), file=self.stream, flush=True)

    def _disk(self, s: Status) -> str:
        d = s.disk
        free = f"{d.free_bytes / 1e9:.1f} GB free" if d.free_bytes >= 0 else "free ?"
        left = f", {d.minutes_left:.0f} min left" if d.minutes_left is not None else ""
        return f"disk {free}{left}; {s.file} (part {s.part}) {s.bytes_written / 1e6:.1f} MB"

    def line(self, s: Status) -> str:
        """One plain line: time, per-topic rates, drops, disk."""
        rates = " ".join(
            f"{t.rsplit('/', 2)[-2]}={self.rates.get(t, 0):.0f}/{e:.0f}Hz" for t, e in self.expected.items()
        )
        drops = sum(s.drops.values())
        return (
            f"[{s.elapsed_s:7.1f} s] {sum(s.topics.values())} msgs {rates} drops={drops} "
            f"{self.gnss.text()}; {self._disk(s)}"
            + (f" WARNING {s.disk.warning}" if s.disk.warning else "")
            + (f"; {s.online}" if s.online else "")
        )

    def table(self, s: Status) -> Any:
        """The rich renderable."""
        from rich.console import Group
        from rich.table import Table
        from rich.text import Text

        t = Table(title=f"sov record  {s.elapsed_s:.0f} s", expand=False)
        for col in ("topic", "rate Hz", "expected", "messages", "dropped"):
            t.add_column(col, justify="left" if col == "topic" else "right")
        for topic in sorted(s.topics):
            exp = self.expected.get(topic)
            rate = self.rates.get(topic, 0.0)
            low = exp is not None and rate < 0.95 * exp and self._prev is not None and s.elapsed_s > 3
            dropped = s.drops.get(topic, 0)
            t.add_row(
                topic,
                Text(f"{rate:.1f}", style="bold red" if low else ""),
                "" if exp is None else f"{exp:g}",
                str(s.topics[topic]),
                Text(str(dropped), style="bold red" if dropped else ""),
            )
        d = Table(title="devices", expand=False)
        for col in ("device", "crc/checksum", "gaps", "lost", "reconnects", "drift ppm", "offset ms"):
            d.add_column(col, justify="left" if col == "device" else "right")
        for name, st in s.devices.items():
            d.add_row(
                name,
                str(st.get("crc_errors", st.get("decode_errors", 0))),
                str(st.get("gaps", st.get("frames_dropped", 0))),
                str(st.get("samples_lost", st.get("epochs_missed", 0))),
                str(st.get("reconnects", 0)),
                str(st.get("clock_drift_ppm", "")),
                str(st.get("clock_offset_ms", "")),
            )
        lab = s.label
        foot = [
            Text(self.gnss.text()),
            Text(self._disk(s), style="bold red" if s.disk.warning else ""),
            Text(f"labels: road {lab.get('road_type') or '?'}, {lab.get('lighting') or '?'}  (? for keys)"),
            *([Text(s.online)] if s.online else []),
        ]
        if s.disk.warning:
            foot.append(Text("WARNING " + s.disk.warning, style="bold red"))
        foot += [Text(n) for n in self.notes]
        return Group(t, d, *foot)

    def close(self) -> None:
        """Stop the live display."""
        if self._live is not None:
            self._live.stop()
            self._live = None
