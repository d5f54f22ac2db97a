"""Streaming alignment: windows cut while a drive streams in, with the offline code.

:class:`StreamingAligner` takes tactile samples, GNSS speed and fix quality, labels and
camera frame times in pieces (as the recorder gets them), keeps s(t) by the same running
trapezoid and direction walk as :meth:`Odometry.from_speed` (:func:`trapezoid`,
:class:`SpeedSign`), picks keyframes with the same :class:`KeyframePicker` as
:func:`select_keyframes`, and cuts each keyframe's window with the same :func:`cut_windows`
once the data reaches past its far end (plus the anti-aliasing filter's margin). So a
keyframe's realised window is out about ``(lever + d_far + 1.3 m) / v`` after the frame,
plus the drivers' hold, and equals what ``sov align --odometry rtk`` cuts from the log.

s(t) is RTK's: the wheel-fused odometry fits the circumference over ±100 m of road
(wheel.py), which a live stream does not have yet. Old samples are dropped once no
pending keyframe needs them, so memory stays bounded on a long drive.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from sovkit.alignment.odometry import Odometry, SpeedSign, speed_at_exposure, trapezoid
from sovkit.alignment.streams import labels_at
from sovkit.alignment.windows import FILTER_MARGIN_M, KeyframePicker, Window, WindowParams, cut_windows

F64 = npt.NDArray[np.float64]
I64 = npt.NDArray[np.int64]
Keys = npt.NDArray[np.intp]
READY_MARGIN_M = FILTER_MARGIN_M + 1.0  # road past the far end that must have arrived before a window is cut
KEEP_NS = 2_000_000_000  # samples kept before the oldest pending keyframe


@dataclass
class Realised:
    """The outcome of one keyframe: its window, or why it has none."""

    key: int  # frame number (0-based, in arrival order)
    t0_ns: int
    window: Window | None
    reason: str = ""  # rejection reason (windows.REASONS) when window is None


class _Buffer:
    """Growing time-ordered arrays, appended in pieces, trimmed from the front."""

    def __init__(self, width: int = 0) -> None:
        self.t: list[I64] = []
        self.v: list[F64] = []
        self.width = width
        self._t: I64 = np.zeros(0, np.int64)
        self._v: F64 = np.zeros((0, width)) if width else np.zeros(0)
        self.dirty = False

    def add(self, t: I64, v: F64) -> None:
        if len(t):
            self.t.append(np.asarray(t, np.int64))
            self.v.append(np.asarray(v, np.float64))
            self.dirty = True

    def arrays(self) -> tuple[I64, F64]:
        if self.dirty:
            self._t = np.concatenate([self._t, *self.t])
            self._v = np.concatenate([self._v, *self.v])
            self.t, self.v, self.dirty = [], [], False
        return self._t, self._v

    def trim(self, before_ns: int) -> None:
        t, v = self.arrays()
        i = max(int(np.searchsorted(t, before_ns, side="left")) - 1, 0)
        if i > 0:
            self._t, self._v = t[i:], v[i:]


@dataclass
class StreamingAligner:
    """Keyframe windows of a live drive (see the module docstring).

    ``every_m`` > 0: keyframes are picked here, as ``sov align`` picks them; ``None``: only
    the frames passed to :meth:`request` are cut (the recorder's live keyframes).
    """

    params: WindowParams
    lever_m: float  # x_reference - x_wheel
    every_m: float | None = None
    tactile: _Buffer = field(default_factory=lambda: _Buffer(3))
    speed: _Buffer = field(default_factory=lambda: _Buffer(2))  # (s, signed v)
    quality: _Buffer = field(default_factory=_Buffer)
    label_t: list[int] = field(default_factory=list)
    labels: list[tuple[str, str]] = field(default_factory=list)
    frames: int = 0  # frames seen
    pending: dict[int, int] = field(default_factory=dict)  # key -> t0 of keyframes not cut yet
    _undecided: list[tuple[int, int]] = field(default_factory=list)  # (key, t0) frames waiting for s(t0)
    _sign: SpeedSign = field(default_factory=SpeedSign)
    _s_last: float = 0.0
    _t_last: int | None = None
    _v_last: float = 0.0
    _picker: KeyframePicker | None = None

    def __post_init__(self) -> None:
        if self.every_m is not None:
            self._picker = KeyframePicker(self.every_m)

    # inputs -------------------------------------------------------------------------------

    def add_tactile(self, t_ns: I64, accel: F64) -> None:
        """Samples [n] ns and [n, 3] m/s² (radial, tangential, lateral), in time order."""
        self.tactile.add(t_ns, accel)

    def add_speed(self, t_ns: I64, east: F64, north: F64) -> None:
        """GNSS velocity samples (m/s east and north), in time order: s(t) grows by the trapezoid."""
        if not len(t_ns):
            return
        v = np.hypot(east, north)
        course = np.degrees(np.arctan2(east, north)) % 360.0
        v = v * self._sign.signs(v, course)
        t = np.asarray(t_ns, np.int64)
        if self._t_last is None:
            s = trapezoid(t, v)
        else:  # continue from the last sample, exactly as one integration over the whole stream
            s = trapezoid(np.concatenate(([self._t_last], t)), np.concatenate(([self._v_last], v)), self._s_last)[1:]
        self._t_last, self._v_last, self._s_last = int(t[-1]), float(v[-1]), float(s[-1])
        self.speed.add(t, np.stack([s, v], axis=1))

    def add_quality(self, t_ns: I64, quality: npt.NDArray[np.integer]) -> None:
        """Fix quality (GGA-like) at ``t_ns``."""
        self.quality.add(t_ns, np.asarray(quality, np.float64))

    def add_label(self, t_ns: int, road_type: str, lighting: str) -> None:
        """A label in force from ``t_ns``."""
        self.label_t.append(int(t_ns))
        self.labels.append((road_type, lighting))

    def add_frame(self, t0_ns: int) -> int:
        """A camera frame (its measured time); returns its frame number."""
        key = self.frames
        self.frames += 1
        if self._picker is not None:
            self._undecided.append((key, int(t0_ns)))
        return key

    def request(self, key: int, t0_ns: int) -> None:
        """Cut the window of frame ``key`` (at ``t0_ns``) when its road has been crossed."""
        self.pending[key] = int(t0_ns)

    # state --------------------------------------------------------------------------------

    def odometry(self) -> Odometry:
        """s(t) so far (the kept part)."""
        t, sv = self.speed.arrays()
        return Odometry(t, sv[:, 0].copy(), sv[:, 1].copy())

    def distance_ahead(self, t_ns: int) -> tuple[float, float]:
        """(s, v) at a frame's exposure ``t_ns``, for live keyframes.

        v is :func:`speed_at_exposure`, the speed of the newest epoch at or before ``t_ns`` among
        those received (what ``sov align`` writes as ``speed_t0_mps`` once that epoch is in);
        s is dead-reckoned from that epoch. Before any epoch at or before ``t_ns``: v = 0 (not
        known) and s extrapolated back from the oldest one.
        """
        if self._t_last is None:
            return 0.0, 0.0
        t, sv = self.speed.arrays()
        v = float(speed_at_exposure(t, sv[:, 1], t_ns))
        i = max(int(np.searchsorted(t, t_ns, side="right")) - 1, 0)  # the epoch v is from (else the oldest)
        known = np.isfinite(v)
        return float(sv[i, 0] + (v if known else sv[i, 1]) * (t_ns - int(t[i])) / 1e9), v if known else 0.0

    # output -------------------------------------------------------------------------------

    def poll(self, *, final: bool = False) -> list[Realised]:
        """Keyframes decided and windows cut since the last call (``final``: the stream has ended)."""
        odo = self.odometry()
        self._pick(odo, final)
        if not self.pending or len(odo.t_ns) < 2:
            return self._flush_final() if final else []
        tac_t, tac = self.tactile.arrays()
        keys = np.array(sorted(self.pending), dtype=np.intp)
        t0 = np.array([self.pending[k] for k in keys.tolist()], dtype=np.int64)
        if not final:
            keys, t0 = self._ready(odo, tac_t, keys, t0)
        out: list[Realised] = []
        if len(keys):
            q_t, q = self.quality.arrays()
            label_t = np.asarray(self.label_t, dtype=np.int64)
            res = cut_windows(
                odo,
                tac_t,
                tac,
                t0,  # the keyframes' times, cut as keys 0..n-1
                self.params,
                lever_m=self.lever_m,
                quality_t_ns=q_t if len(q_t) else None,
                quality=q.astype(np.int64) if len(q_t) else None,
                labels_at=(lambda ts: labels_at(label_t, self.labels, ts)) if self.labels else None,
                keys=np.arange(len(keys), dtype=np.intp),
                gnss_t_ns=odo.t_ns,
            )
            done = dict(zip(res.keyframes, res.windows, strict=True))
            for i, (k, t) in enumerate(zip(keys.tolist(), t0.tolist(), strict=True)):
                out.append(Realised(k, t, done.get(i), res.reasons.get(i, "")))
                del self.pending[k]
        self._trim()
        return out + (self._flush_final() if final else [])

    def _pick(self, odo: Odometry, final: bool) -> None:
        """Keyframes among the frames whose s(t0) is known (all of them at the end)."""
        if self._picker is None or not self._undecided or not len(odo.t_ns):
            return
        last = int(odo.t_ns[-1])
        n = len(self._undecided) if final else sum(1 for _, t in self._undecided if t <= last)
        ready, self._undecided = self._undecided[:n], self._undecided[n:]
        if ready:
            t0 = np.array([t for _, t in ready], dtype=np.int64)
            for (k, t), chosen in zip(ready, self._picker.pick(odo.at(t0)).tolist(), strict=True):
                if chosen:
                    self.pending[k] = t

    def _ready(
        self, odo: Odometry, tac_t: I64, keys: npt.NDArray[np.intp], t0: I64
    ) -> tuple[npt.NDArray[np.intp], I64]:
        """The keyframes whose road (and the filter's margin past it) the stream has already crossed."""
        if not len(tac_t):
            return keys[:0], t0[:0]
        p = self.params
        far = odo.at(t0) + self.lever_m + p.d_far + READY_MARGIN_M
        t_far = odo.times_at(far, t0)
        q_t, _ = self.quality.arrays()
        q_end = int(q_t[-1]) if len(q_t) else np.iinfo(np.int64).max
        ok = (t_far >= 0) & (t_far < int(tac_t[-1])) & (t_far <= q_end)
        return keys[ok], t0[ok]

    def _flush_final(self) -> list[Realised]:
        out = [Realised(k, t, None, "past_end") for k, t in sorted(self.pending.items())]
        self.pending.clear()
        return out

    def _trim(self) -> None:
        """Drop samples that no keyframe still to come can need."""
        oldest = [*self.pending.values(), *(t for _, t in self._undecided[:1])]
        if self._picker is None and not oldest and self._t_last is not None:
            oldest = [self._t_last]  # live keyframes come at the newest time
        if not oldest:
            return
        before = min(oldest) - KEEP_NS
        for buf in (self.tactile, self.speed, self.quality):
            buf.trim(before)
