"""Align one log, chunk by chunk: windows, rows and keyframe JPEGs of bounded memory.

:class:`LogAligner` reads a log's streams (camera frames as headers only, unless the log is
small enough to keep every JPEG: :func:`sovkit.alignment.streams.inline_jpegs`), computes s(t)
and the keyframes, then cuts ``CHUNK_FRAMES`` keyframes at a time and reads only their
JPEGs. :func:`align_log` collects every chunk in memory (tests, small logs);
:func:`stage_log` (the task a worker runs) writes them to a dataset's staging area, from
which :class:`sovkit.alignment.store.DatasetWriter` commits them.
"""

from __future__ import annotations

import os
import uuid
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.dataset import LogPairs, row_schema, sha256_file
from sovkit.alignment.labels import LabelRow, labels_for
from sovkit.alignment.odometry import Odometry, drift_report, enu_from_wgs84, speed_at_exposure
from sovkit.alignment.road import road_channel
from sovkit.alignment.store import Staged, image_dir
from sovkit.alignment.streams import Streams, load_streams
from sovkit.alignment.wheel import WheelResult, wheel_odometry
from sovkit.alignment.windows import WindowCutter, WindowParams, lever_arm_of, select_keyframes
from sovkit.errors import SovError

CHUNK_FRAMES = 256  # keyframes cut (and JPEGs held) at a time
Chunk = tuple[list[dict[str, Any]], npt.NDArray[np.float32], npt.NDArray[np.float32] | None, list[bytes]]


def lever_arm(streams: Streams, params: WindowParams) -> float:
    """x_reference - x_wheel from the log's geometry (0 for unknown positions)."""
    return lever_arm_of(streams.geometry, streams.wheel, streams.camera, params.reference)


ACCEPTED_FIX = {"rtk-fixed": [4], "rtk-float": [4, 5], "any": list(range(1, 10))}


@dataclass
class LogOdometry:
    """s(t) of one drive, what gave it, where it bridges GNSS trouble, and the drift report."""

    odo: Odometry
    label: str  # rtk | fused | wheel
    bridged: list[tuple[int, int]]
    info: dict[str, Any]
    wheel: WheelResult | None = None  # pulses and revolutions (also when the check fell back)
    rtk: Odometry | None = None  # the RTK speed odometry (gives every row's speed_t0_mps, whatever gives s(t))


def log_odometry(streams: Streams, params: WindowParams) -> LogOdometry:
    """RTK s(t), replaced by wheel odometry (``params.odometry``) when the tire signal passes the check."""
    rtk = Odometry.from_speed(streams.gnss_t, streams.speed, streams.course_deg)
    info: dict[str, Any] = {}
    if len(streams.fix_t) > 2:
        enu = enu_from_wgs84(streams.fix_lla[:, 0], streams.fix_lla[:, 1], streams.fix_lla[:, 2])
        info = drift_report(rtk, Odometry.from_positions(streams.fix_t, enu))
    if params.odometry == "rtk" and params.channels == "raw":
        return LogOdometry(rtk, "rtk", [], {**info, "mode": "rtk"}, rtk=rtk)
    has_q = len(streams.quality_t) > 0
    wheel = wheel_odometry(
        streams.tactile_t,
        streams.tactile,
        rtk,
        streams.gnss_t,
        quality_t=streams.quality_t if has_q else None,
        quality_ok=np.isin(streams.quality, ACCEPTED_FIX[params.fix]) if has_q else None,
        mode="fused" if params.odometry == "rtk" else params.odometry,
        max_gnss_gap_s=params.max_gnss_gap_s,
        max_bridge_s=params.max_bridge_s,
        fit_m=params.wheel_fit_m,
    )
    info.update(wheel.info)
    if params.odometry == "rtk":  # the wheel only for the road channel's phase
        return LogOdometry(rtk, "rtk", [], {**info, "mode": "rtk"}, wheel, rtk)
    if wheel.odo is None:
        return LogOdometry(rtk, "rtk", [], info, wheel, rtk)
    return LogOdometry(wheel.odo, params.odometry, wheel.bridged, info, wheel, rtk)


def align_streams(
    streams: Streams, params: WindowParams, keys: npt.NDArray[np.intp] | None = None, odo: LogOdometry | None = None
) -> tuple[Any, LogOdometry]:
    """Windows of one drive (or of the keyframes ``keys``) and its odometry."""
    if odo is None:
        odo = log_odometry(streams, params)
    return window_cutter(streams, params, odo).cut(keys), odo


def window_cutter(streams: Streams, params: WindowParams, odo: LogOdometry) -> WindowCutter:
    """What cuts this drive's windows (:func:`sovkit.alignment.windows.cut_windows`), chunk after chunk."""
    return WindowCutter(
        odo.odo,
        streams.tactile_t,
        streams.tactile,
        streams.frame_t,
        params,
        lever_m=lever_arm(streams, params),
        quality_t_ns=streams.quality_t if len(streams.quality_t) else None,
        quality=streams.quality if len(streams.quality) else None,
        labels_at=streams.label_at if streams.labels else None,
        gnss_t_ns=streams.gnss_t,
        bridged=odo.bridged,
        label=odo.label,
    )


class LogAligner:
    """One log's pairs, ``CHUNK_FRAMES`` keyframes at a time (see :meth:`chunks`)."""

    def __init__(self, path: str | Path, params: WindowParams, labels: list[LabelRow] | None = None) -> None:
        self.path = Path(path)
        self.params = params
        self.streams = load_streams(self.path, wheel=params.wheel, camera=params.camera)
        s = self.streams
        if labels is not None and len(s.tactile_t):
            starts, values = labels_for(labels, self.path.name, int(s.tactile_t[0]))
            s.label_t, s.labels = np.asarray(starts, dtype=np.int64), values
        self.odo = log_odometry(s, params)
        self.odometry: dict[str, Any] = {**self.odo.info, "truncated": float(s.truncated)}
        self.keys = select_keyframes(s.frame_t, self.odo.odo, params.keyframe_every_m)
        if params.channels != "raw":  # cut the road residual with the raw signal: [n, 6] (both) or [n, 3]
            w = self.odo.wheel
            if w is not None and len(w.pulses):
                road = road_channel(s.tactile_t, s.tactile, w.pulses, w.count, w.seg)
                self.odometry["road"] = "wheel-synchronous average removed"
            else:
                road = road_channel(s.tactile_t, s.tactile, np.zeros(0), np.zeros(0, np.int64), np.zeros(0, np.int64))
                self.odometry["road"] = "no wheel phase: moving mean over 0.2 s removed"
            s.tactile = np.hstack([s.tactile, road]) if params.channels == "both" else road
        self.cutter = window_cutter(s, params, self.odo)
        self.rejected: Counter[str] = Counter()
        self.pairs = 0

    def _quality_at(self, t: list[int]) -> list[int]:
        """The fix quality in force at each time (-1 without a quality stream)."""
        s = self.streams
        if not len(s.quality):
            return [-1] * len(t)
        i = np.maximum(np.searchsorted(s.quality_t, np.asarray(t, dtype=np.int64), side="right") - 1, 0)
        return [int(x) for x in s.quality[i].tolist()]

    def chunks(self, images: str = "", size: int = CHUNK_FRAMES) -> Iterator[Chunk]:
        """(rows, tactile [n, 3, L], road [n, 3, L] or None, JPEGs) per chunk; rows name ``images``/<t0>.jpg."""
        s, sha = self.streams, ""
        jpegs = s.jpegs(self.keys.tolist())  # one walk through the log for all chunks
        for a in range(0, len(self.keys), size):
            res = self.cutter.cut(self.keys[a : a + size])
            self.rejected.update(res.rejected)
            wanted = set(res.keyframes)
            last = int(self.keys[min(a + size, len(self.keys)) - 1])
            picked: dict[int, bytes] = {}
            if wanted:
                for k, jpeg in jpegs:
                    if k in wanted:
                        picked[k] = jpeg
                    if k >= last:
                        break
            rows = []
            rtk = self.odo.rtk if self.odo.rtk is not None else self.odo.odo
            t0s = [w.t0_ns for w in res.windows]
            v_t0 = speed_at_exposure(rtk.t_ns, rtk.v_mps, t0s).tolist()
            row_labels, fixes = s.label_at(t0s), self._quality_at(t0s)
            for w, speed_t0, (road_type, light), fix in zip(res.windows, v_t0, row_labels, fixes, strict=True):
                rows.append(
                    {
                        "source": self.path.name,
                        "source_sha256": sha,
                        "t0_ns": w.t0_ns,
                        "t1_ns": w.t1_ns,
                        "t2_ns": w.t2_ns,
                        "s0_m": w.s0_m,
                        "speed_t0_mps": speed_t0,  # the model's condition: known at the frame
                        "speed_mps": w.speed_mps,  # mean over the road ahead: never a model input
                        "samples": w.samples,
                        "road_type": road_type,
                        "lighting": light,
                        "fix_quality": fix,
                        "odometry": w.odometry,
                        "image": f"{images}/{w.t0_ns}.jpg",
                        "segment": 0,
                    }
                )
            c = 6 if self.params.channels == "both" else 3
            data = res.data if res.data is not None else np.zeros((0, c, self.params.length), np.float32)
            tactile, road = (data[:, :3].copy(), data[:, 3:].copy()) if c == 6 else (data, None)
            self.pairs += len(rows)
            yield rows, tactile, road, [picked[k] for k in res.keyframes]

    @property
    def keyframes(self) -> int:
        """Keyframes looked at so far (pairs + rejected)."""
        return self.pairs + sum(self.rejected.values())


def align_log(path: str | Path, params: WindowParams, labels: list[LabelRow] | None = None) -> LogPairs:
    """All pairs of one log, in memory (errors in the log: an empty result with ``error``)."""
    path = Path(path)
    sha = sha256_file(path)
    try:
        aligner = LogAligner(path, params, labels)
    except SovError as exc:
        return LogPairs(path.name, sha, [], np.zeros((0, 3, params.length), np.float32), [], error=str(exc))
    rows: list[dict[str, Any]] = []
    tactile, road, jpegs = [], [], []
    for r, t, g, j in aligner.chunks(image_dir(path.name, sha)):
        for row in r:
            row["source_sha256"] = sha
        rows += r
        tactile.append(t)
        road += [g] if g is not None else []
        jpegs += j
    data = np.concatenate(tactile) if tactile else np.zeros((0, 3, params.length), np.float32)
    pairs = LogPairs(path.name, sha, rows, data, jpegs, dict(aligner.rejected), aligner.keyframes, aligner.odometry)
    pairs.road = np.concatenate(road) if road else None
    return pairs


def _write_new(path: Path, data: bytes) -> None:
    """Write a file under a temporary name and rename it into place (never a partial file)."""
    tmp = path.with_name(f"{path.name}.tmp-{uuid.uuid4().hex[:8]}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def stage_log(
    path: str | Path,
    sha: str,
    dataset: str | Path,
    params: WindowParams,
    labels: list[LabelRow] | None = None,
) -> Staged:
    """Align one log into ``dataset``'s staging area and image folder (the task of a worker).

    The JPEGs go straight to their final place (immutable, content-named files); the rows and
    windows to a staging folder of their own, which the dataset's writer commits. What a
    killed worker leaves is never referenced and is removed when the dataset is next opened.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    path, root = Path(path), Path(dataset)
    images = image_dir(path.name, sha)
    staged = Staged(path.name, str(path.resolve()), sha, images)
    try:
        aligner = LogAligner(path, params, labels)
    except SovError as exc:
        staged.error = str(exc)
        return staged
    out = root / ".staging" / f"{sha[:16]}-{uuid.uuid4().hex[:8]}"
    out.mkdir(parents=True)
    (root / images).mkdir(parents=True, exist_ok=True)
    schema = row_schema()
    road_out = (out / "road.f32").open("wb") if params.channels == "both" else None
    with (out / "tactile.f32").open("wb") as tac, pq.ParquetWriter(out / "rows.parquet", schema) as rows_out:
        for rows, tactile, road, jpegs in aligner.chunks(images):
            for row, jpeg in zip(rows, jpegs, strict=True):
                row["source_sha256"] = sha
                _write_new(root / row["image"], jpeg)
            tac.write(np.ascontiguousarray(tactile, dtype=np.float32).tobytes())
            if road_out is not None and road is not None:
                road_out.write(np.ascontiguousarray(road, dtype=np.float32).tobytes())
            if rows:
                rows_out.write_table(pa.Table.from_pylist(rows, schema=schema))
        for f in (tac, road_out):
            if f is not None:
                f.flush()
                os.fsync(f.fileno())
    if road_out is not None:
        road_out.close()
    staged.pairs, staged.keyframes = aligner.pairs, aligner.keyframes
    staged.rejected, staged.odometry, staged.dir = dict(aligner.rejected), aligner.odometry, str(out)
    return staged
