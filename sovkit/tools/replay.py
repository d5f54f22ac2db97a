"""Hardware-in-the-loop replay: a recorded drive's raw streams back through fake devices.

:class:`Replay` reads the raw topics of a log and re-emits them through the same
boundaries as the hardware, at their original receive times (or ``speed`` times faster):

* ``/tire/<wheel>/raw`` serial chunks -> a pty (:class:`~sovkit.sim.fakes.pty.PtyLink`);
* ``/tire/<wheel>/raw`` CAN frames -> a fake slcan adapter on a pty, or any python-can bus
  (``virtual:CH`` in-process, ``udp_multicast:GROUP`` across processes);
* ``<gnss>/raw`` chunks (else ``<gnss>/nmea`` sentences) -> a pty;
* camera JPEGs -> an image folder for the fake camera (``backend: fake``), which delivers
  them at the log's frame rate (times ``speed``) from when the recorder opens it.

It writes the rig that ``sov record`` uses to record them again: the log's own device
settings (clock calibration included) with the ports pointed at the links. Real third-party
logs replay the same way: CAN logs python-can reads (``.asc``, ``.blf``, ``.trc``, ...) as a
``tire-can`` device, NMEA text logs (gpsd) through :class:`~sovkit.sim.fakes.gnss.FakeGnss`
at their epoch timing. The send thread waits until every serial reader is present, so no
byte is lost before the recorder opens its ports.
"""

from __future__ import annotations

import heapq
import json
import struct
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from sovkit.acquisition.recorder import SESSION_METADATA
from sovkit.alignment.mcap_fast import read_topics
from sovkit.errors import ConfigError
from sovkit.schemas.can_frame import FD_FRAME_SCHEMA, FRAME_SCHEMA, frame_codec
from sovkit.schemas.raw import RawChunkCodec
from sovkit.schemas.registry import decoder
from sovkit.sim.fakes.pty import PtyLink
from sovkit.sim.fakes.timing import sleep_until
from sovkit.timebase import now_ns

CAN_SUFFIXES = (".asc", ".blf", ".trc", ".csv", ".db", ".mf4")
NMEA_SUFFIXES = (".nmea", ".log", ".txt", ".ubx")
Send = Callable[[Any], bool]


@dataclass
class Target:
    """One device the replay plays: where its data goes and what it sends (time ns, payload)."""

    name: str
    rig: dict[str, Any]  # the device's entry in the written rig
    events: list[tuple[int, Any]] = field(default_factory=list)  # (original ns, bytes | can.Message)
    sink: Any = None  # PtyLink, SlcanAdapter or BusSink
    sent: int = 0
    failed: int = 0


def _is_nmea_text(path: Path) -> bool:
    head = path.read_bytes()[:4096]
    return any(line.lstrip().startswith((b"$", b"!")) for line in head.splitlines()[:20])


class Replay:
    """Replay ``log`` into links under ``link_dir``; :meth:`start`, then :meth:`wait` or :meth:`stop`."""

    def __init__(
        self,
        log: str | Path,
        link_dir: str | Path,
        *,
        speed: float = 1.0,
        can: str | None = None,
        tail_s: float = 2.0,
    ) -> None:
        if not speed > 0:
            raise ConfigError(f"--speed {speed}: expected a positive factor")
        self.log, self.speed, self.can, self.tail_s = Path(log), speed, can, tail_s
        if not self.log.is_file():
            raise ConfigError(f"{self.log}: no such log")
        self.link_dir = Path(link_dir).resolve()
        self.link_dir.mkdir(parents=True, exist_ok=True)
        self.targets: list[Target] = []
        self.rig: dict[str, Any] = {"rig": "replay", "devices": {}}
        self._gnss_text: Any = None  # FakeGnss for NMEA text logs
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.started_ns: int | None = None
        suffix = self.log.suffix.lower()
        if suffix == ".mcap":
            self._from_mcap()
        elif suffix in CAN_SUFFIXES:
            self._from_can_log()
        elif suffix in NMEA_SUFFIXES and _is_nmea_text(self.log):
            self._from_nmea_text()
        else:
            raise ConfigError(
                f"{self.log}: cannot replay; expected an MCAP log, a CAN log ({', '.join(CAN_SUFFIXES)}) "
                "or an NMEA text log"
            )
        if not self.rig["devices"]:
            raise ConfigError(f"{self.log}: no raw topics to replay (a log recorded without raw data?)")

    # building the targets --------------------------------------------------------------

    def _can_rig(self, name: str, cfg: dict[str, Any]) -> tuple[dict[str, Any], Any]:
        from sovkit.sim.fakes.can_sinks import BusSink, SlcanAdapter  # python-can: the can extra

        rig = {**cfg, "kind": "tire-can"}
        rig.pop("options", None)
        if self.can is None:
            link = self.link_dir / name
            rig.update(interface="slcan", channel=str(link), options={"sleep_after_open": 0.05})
            return rig, SlcanAdapter(link)
        interface, sep, channel = self.can.partition(":")
        if not sep or interface not in ("virtual", "udp_multicast", "socketcan"):
            raise ConfigError(f"--can {self.can!r}: expected virtual:CH, udp_multicast:GROUP or socketcan:IFACE")
        rig.update(interface=interface, channel=channel)
        return rig, BusSink(interface, channel, fd=bool(cfg.get("fd", False)))

    def _pty(self, name: str, cfg: dict[str, Any]) -> tuple[dict[str, Any], PtyLink]:
        link = self.link_dir / name
        return {**cfg, "port": str(link)}, PtyLink(link)

    def _from_mcap(self) -> None:
        fast = read_topics(self.log, ["/tire/*/raw", "*/raw", "*/nmea", "/camera/*/image/compressed"])
        session = fast.metadata.get(SESSION_METADATA)
        if session is None:
            raise ConfigError(f"{self.log}: no sov_session metadata; only sovkit logs say which device is which")
        self.rig["rig"] = f"{session.get('rig', 'rig')}-replay"
        if session.get("geometry"):
            self.rig["geometry"] = json.loads(session["geometry"])
        for name, cfg in json.loads(session.get("devices", "{}")).items():
            kind = cfg.get("kind")
            if kind in ("tire-serial", "tire-can"):
                arr = fast.topics.get(f"/tire/{cfg.get('wheel')}/raw")
                if arr is None:
                    continue
                payloads = arr.payloads()
                if arr.schema_name in (FRAME_SCHEMA, FD_FRAME_SCHEMA):
                    rig, sink = self._can_rig(name, cfg)
                    codec = frame_codec(_frame_id(payloads), fd=arr.schema_name == FD_FRAME_SCHEMA)
                    times = arr.log_time.tolist()
                    events = [(t, _can_message(codec.decode(p))) for t, p in zip(times, payloads, strict=True)]
                else:
                    rig, sink = self._pty(name, cfg)
                    events = _chunks(arr.log_time, payloads)
            elif kind == "nmea-serial":
                prefix = cfg.get("topic_prefix", "/gnss")
                rig, sink = self._pty(name, {**cfg, "init_commands": [], "ntrip": None})
                raw, nmea = fast.topics.get(f"{prefix}/raw"), fast.topics.get(f"{prefix}/nmea")
                if raw is not None and len(raw):
                    events = _chunks(raw.log_time, raw.payloads())
                elif nmea is not None:
                    dec = decoder("nmea_msgs/msg/Sentence")
                    events = [
                        (int(t), dec(p).sentence.encode("ascii", "replace") + b"\r\n")
                        for t, p in zip(nmea.log_time.tolist(), nmea.payloads(), strict=True)
                    ]
                else:
                    continue
            elif kind == "camera":
                arr = fast.topics.get(f"/camera/{name}/image/compressed")
                if arr is None or not len(arr):
                    continue
                rig = self._camera_folder(name, cfg, arr.payloads())
                self.rig["devices"][name] = rig
                continue
            else:
                continue
            self.rig["devices"][name] = rig
            self.targets.append(Target(name, rig, events, sink))
        # targets first (in the order zip pairs them with devices), then the camera folders
        cams = {n: r for n, r in self.rig["devices"].items() if r.get("kind") == "camera"}
        self.rig["devices"] = {t.name: t.rig for t in self.targets} | cams

    def _camera_folder(self, name: str, cfg: dict[str, Any], jpegs: list[bytes]) -> dict[str, Any]:
        folder = self.link_dir / name
        folder.mkdir(exist_ok=True)
        for old in folder.glob("*.jpg"):
            old.unlink()
        dec = decoder("sensor_msgs/msg/CompressedImage")
        for k, msg in enumerate(jpegs):
            (folder / f"{k:06d}.jpg").write_bytes(bytes(dec(msg).data))
        calibration = cfg.get("calibration")
        return {
            "kind": "camera",
            "backend": "fake",
            "device": str(folder),
            "width": cfg.get("width", 1280),
            "height": cfg.get("height", 720),
            "fps": float(cfg.get("fps", 30)) * self.speed,
            "loop": False,
            "calibration": calibration if calibration and Path(calibration).is_file() else None,
        }

    def _from_can_log(self) -> None:
        import can

        name = "tire_can"
        rig, sink = self._can_rig(name, {"wheel": "fl", "rate": 500.0, "bitrate": 500000})
        events = [
            (round(m.timestamp * 1e9), m)
            for m in can.LogReader(str(self.log))
            if not m.is_error_frame and not m.is_remote_frame
        ]
        if any(m.is_fd for _, m in events):
            rig["fd"] = True
        self.rig["rig"] = f"{self.log.stem}-replay"
        self.rig["devices"] = {name: rig}
        self.targets.append(Target(name, rig, events, sink))

    def _from_nmea_text(self) -> None:
        from sovkit.sim.fakes.gnss import FakeGnss

        link = self.link_dir / "gnss"
        self._gnss_text = FakeGnss(link, nmea_log=self.log, speed=self.speed)
        self.rig["rig"] = f"{self.log.stem}-replay"
        self.rig["devices"] = {"gnss": {"kind": "nmea-serial", "port": str(link), "baud": 115200}}

    # running ----------------------------------------------------------------------------

    def write_rig(self, path: str | Path) -> Path:
        """Write the rig for `sov record` (atomically: it appears complete)."""
        path = Path(path)
        tmp = path.with_name(path.name + ".tmp")
        tmp.write_text(yaml.safe_dump(self.rig, sort_keys=False), encoding="utf-8")
        tmp.replace(path)
        return path

    def open(self) -> None:
        """Create every link (ptys, adapters, buses)."""
        for t in self.targets:
            if isinstance(t.sink, PtyLink):
                t.sink.plug()
            else:
                t.sink.open()

    def start(self) -> None:
        """Open the links and start sending in a thread."""
        self.open()
        self._thread = threading.Thread(target=self.run, name="sov-replay", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        for t in self.targets:
            poll = getattr(t.sink, "poll", None)
            if poll is not None:
                poll()
            elif isinstance(t.sink, PtyLink):
                t.sink.read_available()  # drain what the driver writes (init commands)

    def _ready(self) -> bool:
        for t in self.targets:
            if isinstance(t.sink, PtyLink) and not t.sink.reader_present:
                return False
            if hasattr(t.sink, "is_open") and not t.sink.ready():
                return False
        return True

    def run(self) -> None:
        """Wait for the readers, send everything at its time, keep the links ``tail_s``, unplug."""
        if self._gnss_text is not None:
            self._gnss_text.stop_event = self._stop
            self._gnss_text.run()
            return
        while not self._ready() and not self._stop.wait(0.01):
            self._serve()
        if self._stop.is_set():
            return self._close()
        events = list(self._merged())
        t0 = events[0][0] if events else 0
        self.started_ns = start = now_ns() + 100_000_000
        for t_orig, _, target, payload in events:
            sleep_until(start + round((t_orig - t0) / self.speed), self._stop, serve=self._serve)
            if self._stop.is_set():
                break
            if target.sink.write(payload) if isinstance(target.sink, PtyLink) else target.sink.send(payload):
                target.sent += 1
            else:
                target.failed += 1
        end = now_ns() + round(self.tail_s * 1e9)
        while not self._stop.is_set() and now_ns() < end:
            self._serve()
            self._stop.wait(0.01)
        self._close()

    def _merged(self) -> Iterator[tuple[int, int, Target, Any]]:
        def stream(i: int, tgt: Target) -> Iterator[tuple[int, int, Target, Any]]:
            for t_ns, payload in tgt.events:
                yield t_ns, i, tgt, payload

        return heapq.merge(*(stream(i, t) for i, t in enumerate(self.targets)), key=lambda e: (e[0], e[1]))

    def _close(self) -> None:
        for t in self.targets:
            if isinstance(t.sink, PtyLink):
                t.sink.unplug()
            else:
                t.sink.close()

    def wait(self, timeout: float | None = None) -> bool:
        """Wait for the replay to end; True if it did."""
        if self._thread is not None:
            self._thread.join(timeout)
            return not self._thread.is_alive()
        return True

    def stop(self) -> None:
        """End the replay now (links are removed)."""
        self._stop.set()
        if self._gnss_text is not None:
            self._gnss_text.stop()
        self.wait(5.0)

    def duration_s(self) -> float:
        """Seconds the replay sends for (at its speed, without the wait and the tail)."""
        times = [e[0] for t in self.targets for e in t.events[:1] + t.events[-1:]]
        return (max(times) - min(times)) / 1e9 / self.speed if times else 0.0

    def report(self) -> dict[str, Any]:
        """What was sent per device."""
        return {t.name: {"events": len(t.events), "sent": t.sent, "failed": t.failed} for t in self.targets}


def _frame_id(payloads: list[bytes]) -> str:
    """The header frame_id of a topic's messages (CDR: encapsulation, stamp, string length, text)."""
    if not payloads:
        return ""
    (n,) = struct.unpack_from("<I", payloads[0], 12)
    return payloads[0][16 : 16 + n - 1].decode()


def _chunks(log_time: Any, payloads: list[bytes]) -> list[tuple[int, Any]]:
    codec = RawChunkCodec(_frame_id(payloads))
    return [(int(t), codec.decode(p)[1]) for t, p in zip(log_time.tolist(), payloads, strict=True)]


def _can_message(frame: Any) -> Any:
    import can

    return can.Message(
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended,
        is_remote_frame=frame.is_rtr,
        is_error_frame=frame.is_error,
        dlc=frame.dlc,
        data=frame.data,
        is_fd=frame.is_fd,
        bitrate_switch=frame.brs,
        error_state_indicator=frame.esi,
    )
