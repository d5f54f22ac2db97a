"""``sov fake camera SOURCE``: run the fake camera (the rig's ``backend: fake``) on its own.

It delivers frames through the same frame source a rig's fake camera uses, at the
configured rate with the same faults, and optionally writes what it delivered: into a
folder of JPEG files or an MJPEG video (packets muxed as they are, never re-encoded),
which a rig's fake camera can replay. With ``sim:SCENARIO.yaml`` this renders a
simulator scenario once, so later recordings replay it at full rate.
"""

from __future__ import annotations

import argparse
import threading
import time
from fractions import Fraction
from pathlib import Path
from typing import Any

from sovkit.configtools import build
from sovkit.drivers.camera.config import CameraConfig
from sovkit.drivers.camera.source import CapturedFrame, source_class
from sovkit.errors import ConfigError, LogExistsError
from sovkit.tools.signals import on_stop_signal

VIDEO_SUFFIXES = (".mkv", ".avi")


class FrameSink:
    """Write delivered frames to a folder (``frame_<seq>.jpg``) or an MJPEG MKV/AVI."""

    def __init__(self, out: Path, width: int, height: int, fps: float) -> None:
        self.out = out
        self.container: Any = None
        self.t0: int | None = None
        if out.suffix.lower() in VIDEO_SUFFIXES:
            if out.exists():
                raise LogExistsError(f"{out} exists already, not overwriting.")
            import av

            self.container = av.open(str(out), "w")
            self.stream = self.container.add_stream("mjpeg", rate=Fraction(fps).limit_denominator(1001))
            self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, "yuvj420p"
            self.time_base = Fraction(1, 1000)
            self._av = av
        else:
            if out.exists() and any(out.iterdir()):
                raise LogExistsError(f"{out} exists and is not empty, not overwriting.")
            out.mkdir(parents=True, exist_ok=True)

    def write(self, frame: CapturedFrame) -> None:
        """One frame, bytes as delivered."""
        if self.container is None:
            (self.out / f"frame_{frame.sequence:06d}.jpg").write_bytes(frame.jpeg)
            return
        if self.t0 is None:
            self.t0 = frame.stamp_ns
        packet = self._av.Packet(frame.jpeg)
        packet.stream = self.stream
        packet.time_base = self.time_base
        packet.pts = packet.dts = (frame.stamp_ns - self.t0) // 1_000_000
        self.container.mux(packet)

    def close(self) -> None:
        """Finish the video."""
        if self.container is not None:
            self.container.close()


def run(args: argparse.Namespace) -> int:
    """Deliver frames until --seconds, the end of a non-looping source, or SIGINT/SIGTERM."""
    config = build(
        CameraConfig,
        {
            "kind": "camera",
            "backend": "fake",
            "device": args.source,
            "width": args.width,
            "height": args.height,
            "fps": args.fps,
            "drop_every": args.drop_every,
            "jitter_ms": args.jitter_ms,
            "stamp_jitter_ms": args.stamp_jitter_ms,
            "loop": not args.no_loop,
            "seed": args.seed,
            "report": args.report,
        },
        "fake camera",
    )
    if args.seconds is not None and args.seconds <= 0:
        raise ConfigError(f"--seconds {args.seconds}: expected a positive number")
    source = source_class("fake")("fake", config)  # type: ignore[call-arg]
    source.open()
    sink = FrameSink(Path(args.out), config.width, config.height, config.fps) if args.out else None
    stop = threading.Event()

    on_stop_signal(stop.set)
    timer = threading.Timer(args.seconds or 0.0, stop.set)
    timer.daemon = True
    if args.seconds is not None:
        timer.start()
    print(f"fake camera {args.source}: {config.width}x{config.height} at {config.fps:g} fps", flush=True)
    delivered, size, late, started = 0, 0, 0, time.monotonic()
    try:
        for frame in source.frames(stop):
            delivered += 1
            size += len(frame.jpeg)
            late = max(late, frame.log_ns - frame.stamp_ns)
            if sink is not None:
                sink.write(frame)
    finally:
        stop.set()
        timer.cancel()
        source.close()
        if sink is not None:
            sink.close()
    seconds = time.monotonic() - started
    stats = source.stats()
    print(
        f"delivered {delivered} frames ({size / 1e6:.1f} MB) in {seconds:.1f} s, "
        f"dropped {stats.get('fake_dropped', 0)} on purpose, latest delivery {late / 1e6:.1f} ms after capture"
        + (f"; wrote {args.out}" if args.out else "")
    )
    return 0


def add_parser(devices: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``sov fake camera``."""
    p = devices.add_parser(
        "camera",
        help="fake camera from a video file, an image folder or the simulator",
        description="Deliver JPEG frames through the fake camera's frame source at --fps, with "
        "optional dropped frames and jitter, and write them to --out (a folder of JPEG files or an "
        "MJPEG .mkv/.avi, bytes unchanged). SOURCE is an MJPEG video, a folder of JPEG files or "
        "sim:SCENARIO.yaml.",
    )
    p.add_argument("source", help="MJPEG video file, folder of .jpg files, or sim:SCENARIO.yaml")
    p.add_argument("--width", type=int, default=1280, help="frame width the source must have (default 1280)")
    p.add_argument("--height", type=int, default=720, help="frame height (default 720)")
    p.add_argument("--fps", type=float, default=30.0, help="frames per second (default 30)")
    p.add_argument("--seconds", type=float, help="stop after this long (default: until the source ends or Ctrl-C)")
    p.add_argument("--no-loop", action="store_true", help="stop at the end of the video/folder")
    p.add_argument("--drop-every", type=int, default=0, metavar="N", help="drop every Nth frame")
    p.add_argument("--jitter-ms", type=float, default=0.0, help="random delivery latency up to this (stamps exact)")
    p.add_argument("--stamp-jitter-ms", type=float, default=0.0, help="random error of ± this on the reported stamps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", "-o", help="write delivered frames to this folder or .mkv/.avi file")
    p.add_argument("--report", help="write JSON of every frame sent (sequence, true time, sha256) here")
    p.set_defaults(func=run)
