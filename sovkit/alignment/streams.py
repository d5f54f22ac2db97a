"""The streams alignment needs, from one log, as numpy arrays.

Tactile (``/tire/<wheel>/accel``), GNSS speed (``/gnss/velocity``), fix quality
(``/gnss/quality``, else ``/gnss/fix`` status), camera frames (``/camera/<name>/image/compressed``),
labels (``/sov/labels``) and the session's geometry. Fixed-layout topics decode with one
numpy view (see ``sovkit.schemas.cdr_layout``); times are the header stamps (measured time).
"""

from __future__ import annotations

import json
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.acquisition.session import resolve_parts
from sovkit.alignment.frames import iter_payloads
from sovkit.alignment.mcap_fast import FastLog, TopicArrays, read_topics
from sovkit.errors import LogFormatError
from sovkit.schemas.cdr_layout import cdr_dtype, stamp_ns
from sovkit.schemas.registry import decoder

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
NAVSAT_TO_QUALITY = {-1: 0, 0: 1, 1: 2, 2: 4}  # NavSatStatus -> GGA-like quality (GBAS taken as RTK)


@dataclass
class Streams:
    """Arrays of one drive."""

    path: Path
    wheel: str
    tactile_t: I64
    tactile: F64  # [n, 3] m/s² (radial, tangential, lateral)
    tactile_seq: npt.NDArray[np.int64]  # MCAP sequence (sample index incl. lost ones)
    gnss_t: I64
    speed: F64
    course_deg: F64
    quality_t: I64
    quality: npt.NDArray[np.int64]
    camera: str
    frame_t: I64
    frames: TopicArrays  # image message headers (payloads too in a small log; else read per keyframe: :meth:`jpegs`)
    label_t: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    labels: list[tuple[str, str]] = field(default_factory=list)  # (road type, lighting)
    geometry: dict[str, Any] = field(default_factory=dict)
    truncated: bool = False
    fix_t: I64 = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    fix_lla: F64 = field(default_factory=lambda: np.zeros((0, 3)))
    parts: list[Path] = field(default_factory=list)  # a split session's files, in order (else empty)
    part_frames: list[int] = field(default_factory=list)  # camera frames in each part

    def label_at(self, t_ns: npt.ArrayLike) -> list[tuple[str, str]]:
        """(road type, lighting) in force at each time ('', '' before the first label)."""
        return labels_at(self.label_t, self.labels, t_ns)

    def jpegs(self, frames: Iterable[int]) -> Iterator[tuple[int, bytes]]:
        """(frame number, JPEG bytes) of the given frames, read from the log (or its parts) chunk by chunk."""
        topic = f"/camera/{self.camera}/image/compressed"
        wanted = np.unique(np.fromiter(frames, dtype=np.int64))
        if self.frames.blobs is not None or self.frames.fixed is not None:  # kept by the first pass
            held = self.frames.payloads()
            for k in wanted.tolist():
                yield k, image_data(held[k])
            return
        parts = self.parts or [self.path]
        counts = self.part_frames or [len(self.frame_t)]
        first = 0
        for part, n in zip(parts, counts, strict=True):
            mine = wanted[(wanted >= first) & (wanted < first + n)] - first
            for k, message in iter_payloads(part, topic, mine.tolist()):
                yield first + k, image_data(message)
            first += n


def labels_at(label_t: I64, labels: list[tuple[str, str]], t_ns: npt.ArrayLike) -> list[tuple[str, str]]:
    """(road type, lighting) in force at each time ('', '' before the first label)."""
    if not labels:
        return [("", "")] * len(np.atleast_1d(t_ns))
    idx = np.searchsorted(label_t, np.atleast_1d(t_ns), side="right") - 1
    return [labels[i] if i >= 0 else ("", "") for i in idx.tolist()]


def quality_of(message: bytes) -> int:
    """The fix quality of a ``sov_msgs/msg/GnssQuality`` message (header and quality come first)."""
    (fid_len,) = struct.unpack_from("<I", message, 12)  # after encapsulation + stamp
    return int(message[16 + fid_len])  # uint8 quality right after frame_id


def image_data(message: bytes) -> bytes:
    """The ``data`` field of a CompressedImage (after header, frame_id, format)."""
    pos = 4 + 8
    for _ in range(2):  # frame_id, format
        pos += (-(pos - 4)) % 4
        (n,) = struct.unpack_from("<I", message, pos)
        pos += 4 + n
    pos += (-(pos - 4)) % 4
    (n,) = struct.unpack_from("<I", message, pos)
    return message[pos + 4 : pos + 4 + n]


def topic_fields(arrays: TopicArrays) -> Any:
    """A topic's messages as one structured array (their fixed-size CDR fields), columns if read as such."""
    if arrays.columns:
        return arrays.columns
    if len(arrays) == 0:
        return np.zeros(0)
    if arrays.fixed is None:
        payloads = arrays.payloads()
        return np.concatenate([np.frombuffer(p, dtype=cdr_dtype(arrays.schema_name, p)) for p in payloads])
    sample = arrays.fixed[0].tobytes()
    return arrays.view(cdr_dtype(arrays.schema_name, sample))


def quality_series(log: FastLog) -> tuple[I64, npt.NDArray[np.int64]]:
    """(publish time, fix quality) from ``/gnss/quality``, else mapped from ``/gnss/fix``'s status."""
    q = log.topics.get("/gnss/quality")
    if q is not None and len(q):
        # header + quality come first: decode just that prefix of each message
        return q.publish_time, np.asarray([quality_of(b) for b in q.payloads()], dtype=np.int64)
    fix = log.topics.get("/gnss/fix")
    if fix is not None and len(fix):
        arr = topic_fields(fix)
        return fix.publish_time, np.array(
            [NAVSAT_TO_QUALITY.get(int(s), 0) for s in arr["status.status"]], dtype=np.int64
        )
    return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)


STREAM_TOPICS = (
    "/tire/*/accel",
    "/gnss/velocity",
    "/gnss/fix",
    "/gnss/quality",
    "/camera/*/image/compressed",
    "/sov/labels",
    "/sim/truth",
)


def stream_fields(wheel: str = "") -> dict[str, list[str]]:
    """The payload fields alignment decodes, per fixed-layout topic."""
    stamp = ["header.stamp.sec", "header.stamp.nanosec"]
    tire = [*stamp, "linear_acceleration.x", "linear_acceleration.y", "linear_acceleration.z"]
    wheels = {"fr", "fl", "rr", "rl", *([wheel] if wheel else [])}
    return {
        "/gnss/velocity": [*stamp, "twist.twist.linear.x", "twist.twist.linear.y"],
        "/gnss/fix": [*stamp, "latitude", "longitude", "altitude", "status.status"],
        **{f"/tire/{w}/accel": tire for w in sorted(wheels)},
    }


def _concat(arrs: list[TopicArrays]) -> TopicArrays:
    """One topic over consecutive parts of a session (each part's arrays in part order)."""
    if len(arrs) == 1:
        return arrs[0]
    a0 = arrs[0]
    sizes = {a.fixed.shape[1] for a in arrs if a.fixed is not None}
    fixed_ok = all(a.fixed is not None for a in arrs) and len(sizes) == 1
    has_payloads = all(a.fixed is not None or a.blobs is not None for a in arrs)
    records_ok = fixed_ok and all(a.records is not None for a in arrs)
    return TopicArrays(
        a0.topic,
        a0.schema_name,
        np.concatenate([a.log_time for a in arrs]),
        np.concatenate([a.publish_time for a in arrs]),
        np.concatenate([a.sequence for a in arrs]),
        np.concatenate([a.fixed for a in arrs if a.fixed is not None]) if fixed_ok else None,
        None if fixed_ok or not has_payloads else [b for a in arrs for b in a.payloads()],
        np.concatenate([a.records for a in arrs if a.records is not None]) if records_ok else None,
        {k: np.concatenate([a.columns[k] for a in arrs]) for k in a0.columns if all(k in a.columns for a in arrs)},
    )


def _read_session(parts: list[Path], wheel: str) -> tuple[FastLog, list[FastLog]]:
    """Every part of a session read and joined, topic by topic (a drive cut into files is one drive)."""
    # fixed topics decoded per chunk; camera frames: headers only (the keyframes' JPEGs are read in a
    # second pass), unless the session is small enough to hold every JPEG (one pass, no second walk)
    inline = inline_jpegs(parts)
    payload = [t for t in STREAM_TOPICS if inline or not t.startswith("/camera/")]
    logs = [read_topics(p, STREAM_TOPICS, fields=stream_fields(wheel), payload_topics=payload) for p in parts]
    if len(logs) == 1:
        return logs[0], logs
    names = dict.fromkeys(t for log in logs for t in log.topics)
    topics = {t: _concat([log.topics[t] for log in logs if t in log.topics]) for t in names}
    first = logs[0]
    return FastLog(topics, first.schemas, first.channels, first.metadata, logs[-1].truncated), logs


INLINE_JPEG_BYTES = 128 << 20  # a session of at most this many bytes keeps its JPEGs from the first pass


def inline_jpegs(parts: list[Path]) -> bool:
    """Whether a session's camera payloads are kept by the first read (its files hold at most INLINE_JPEG_BYTES)."""
    return sum(p.stat().st_size for p in parts) <= INLINE_JPEG_BYTES


def load_streams(path: str | Path, *, wheel: str = "", camera: str = "") -> Streams:
    """Read what alignment needs from one log or one session (truncated logs: up to the cut)."""
    path = Path(path)
    parts = resolve_parts(path)
    log, part_logs = _read_session(parts, wheel)  # one pass per part
    tires = sorted(t.split("/")[2] for t in log.topics if t.startswith("/tire/") and t.endswith("/accel"))
    cams = sorted(t.split("/")[2] for t in log.topics if t.startswith("/camera/") and t.endswith("/image/compressed"))
    if not tires:
        raise LogFormatError(f"{path}: no /tire/<wheel>/accel topic")
    if not cams:
        raise LogFormatError(f"{path}: no /camera/<name>/image/compressed topic")
    if "/gnss/velocity" not in log.topics:
        raise LogFormatError(f"{path}: no /gnss/velocity topic")
    wheel = wheel or tires[0]
    camera = camera or cams[0]
    if wheel not in tires or camera not in cams:
        raise LogFormatError(f"{path}: wheel {wheel!r} / camera {camera!r} not in log (have {tires} / {cams})")
    tac_topic = log.topics[f"/tire/{wheel}/accel"]
    tac = topic_fields(tac_topic)
    t_tac = stamp_ns(tac) if len(tac) else np.zeros(0, dtype=np.int64)
    acc = (
        np.stack([tac["linear_acceleration.x"], tac["linear_acceleration.y"], tac["linear_acceleration.z"]], axis=1)
        if len(tac)
        else np.zeros((0, 3))
    )
    order = np.argsort(t_tac, kind="stable")
    vel = topic_fields(log.topics["/gnss/velocity"])
    ve, vn = vel["twist.twist.linear.x"], vel["twist.twist.linear.y"]
    t_vel = stamp_ns(vel)
    qt, q = quality_series(log)
    frames = log.topics[f"/camera/{camera}/image/compressed"]
    label_t, labels = label_series(log)
    fix_t, fix_lla = np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    if "/gnss/fix" in log.topics and len(log.topics["/gnss/fix"]):
        fx = topic_fields(log.topics["/gnss/fix"])
        fix_t, fix_lla = stamp_ns(fx), np.stack([fx["latitude"], fx["longitude"], fx["altitude"]], axis=1)
    geometry = json.loads(log.metadata.get("sov_session", {}).get("geometry", "{}") or "{}")
    return Streams(
        path=path,
        wheel=wheel,
        tactile_t=t_tac[order],
        tactile=acc[order],
        tactile_seq=tac_topic.sequence.astype(np.int64)[order],
        gnss_t=t_vel,
        speed=np.hypot(ve, vn),
        course_deg=np.degrees(np.arctan2(ve, vn)) % 360.0,
        quality_t=qt,
        quality=q,
        camera=camera,
        frame_t=frames.publish_time,
        frames=frames,
        label_t=label_t,
        labels=labels,
        geometry=geometry,
        truncated=log.truncated,
        fix_t=fix_t,
        fix_lla=fix_lla,
        parts=parts if len(parts) > 1 else [],
        part_frames=[len(p.topics[frames.topic].log_time) if frames.topic in p.topics else 0 for p in part_logs]
        if len(parts) > 1
        else [],
    )


def _read_string(message: bytes, pos: int) -> tuple[str, int]:
    pos += (-(pos - 4)) % 4
    (n,) = struct.unpack_from("<I", message, pos)
    return message[pos + 4 : pos + 3 + n].decode(), pos + 4 + n


def _truth_labels(log: FastLog) -> tuple[I64, list[tuple[str, str]]]:
    """Labels of a simulated log from ``/sim/truth`` (where the segment index changes)."""
    truth = log.topics.get("/sim/truth")
    if truth is None or not len(truth):
        return np.zeros(0, dtype=np.int64), []
    blobs = truth.payloads()
    (fid,) = struct.unpack_from("<I", blobs[0], 12)
    pos = 16 + fid
    pos += (-(pos - 4)) % 8  # int64 scenario_time_ns
    seg_at = pos + 8 + 3 * 8  # after scenario time, distance, speed, accel
    segments = np.frombuffer(b"".join(b[seg_at : seg_at + 4] for b in blobs), dtype="<u4")
    changes = np.flatnonzero(np.diff(segments.astype(np.int64), prepend=-1) != 0)
    labels = []
    for i in changes.tolist():
        b = blobs[i]
        p = seg_at + 4
        p += (-(p - 4)) % 8
        road, p = _read_string(b, p + 8)  # after segment_start_m
        light, _ = _read_string(b, p)
        labels.append((road, light))
    return truth.publish_time[changes], labels


def label_series(log: FastLog) -> tuple[I64, list[tuple[str, str]]]:
    """(stamp, (road type, lighting)) from ``/sov/labels``, else from ``/sim/truth``."""
    lab = log.topics.get("/sov/labels")
    if lab is None or not len(lab):
        return _truth_labels(log)
    dec = decoder("sov_msgs/msg/Label")
    msgs = [dec(p) for p in lab.payloads()]
    t = np.array([m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in msgs], dtype=np.int64)
    order = np.argsort(t, kind="stable")
    return t[order], [(msgs[i].road_type, msgs[i].lighting) for i in order.tolist()]
