"""Online synesthesia in the recorder: predict each keyframe's tactile window, score it when the tire gets there.

The recorder hands every batch its drivers emit to :meth:`OnlinePredictor.tap` (a
``put_nowait`` on a bounded queue: a device thread never waits; a full queue sheds the
batch for the online side only and counts it). Two threads of their own:

* **align**: decodes the batches into a :class:`StreamingAligner` (the offline window code,
  fed incrementally). A camera frame is a live keyframe when the antenna, dead-reckoned
  from the newest GNSS speed epoch at or before the frame, moved ``every_m`` since the last
  one (the same picker as ``sov align``). That epoch's speed is the model's condition, the
  dataset's ``speed_t0_mps`` (:func:`sovkit.alignment.odometry.speed_at_exposure`). Its
  deadline is ``t0 + (lever + d_near) / v``: the wheel reaches the near end of the road the
  camera saw. The keyframe goes into a one-place slot for the model; a
  keyframe still waiting there when the next arrives is skipped (``skipped_busy``), never
  queued. Once the wheel has crossed a predicted keyframe's road, its realised window is cut
  and goes to scoring.
* **model**: takes the slot; a keyframe whose prediction would be late by the median of the
  model's last 10 compute times is skipped (``skipped_late``; after ``PROBE_AFTER`` in a row one
  is tried anyway); else predicts (the model: its own process, ``vtsyn/live/worker.py``) and publishes
  ``/vtsyn/predicted`` with its latency and whether it met the deadline. Between keyframes
  it scores predictions against their realised windows and publishes ``/vtsyn/score``.

The model (``OnlineModel``) comes from :mod:`sovkit.vtsyn.live.model`, loaded by the command;
this module needs no torch.
"""

from __future__ import annotations

import contextlib
import logging
import queue
import threading
from collections import deque
from collections.abc import Callable, Iterable, Sequence
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from sovkit.acquisition.online_records import PREDICTED_SPEC, SCORE_SPEC, Keyframe, prediction_record, score_record
from sovkit.acquisition.online_stats import OnlineStats
from sovkit.alignment.feed import RecordFeed
from sovkit.alignment.streaming import Realised, StreamingAligner
from sovkit.alignment.streams import image_data, labels_at
from sovkit.alignment.windows import KeyframePicker, WindowParams
from sovkit.record import Record, TopicSpec
from sovkit.timebase import now_ns

log = logging.getLogger(__name__)
F32 = npt.NDArray[np.float32]
POLL_NS = 100_000_000  # realised windows are looked for every 0.1 s
PROBE_AFTER = 5  # keyframes skipped as late in a row before one is tried anyway


class OnlineModel(Protocol):
    """What the predictor needs of a model (sovkit.vtsyn.live.model.LiveModel)."""

    model_id: str
    sampler: str
    steps: int

    def predict(self, jpeg: bytes, speed_mps: float, seed: int = 0) -> F32:
        """[3, L] m/s²."""

    def score(self, predicted: F32, realised: F32) -> dict[str, Any]:
        """freq_ssim, rmse, predicted_class, realised_class."""


class OnlinePredictor:
    """Live prediction and scoring for one wheel and one camera (see the module docstring)."""

    def __init__(
        self,
        model: OnlineModel,
        params: WindowParams,
        lever_m: float,
        wheel: str,
        camera: str,
        *,
        every_m: float = 2.0,
        clock: Callable[[], int] = now_ns,
        realtime: bool = True,
        queue_batches: int = 4096,
    ) -> None:
        self.model, self.params, self.lever_m, self.clock = model, params, lever_m, clock
        self.wheel, self.realtime = wheel, realtime
        self.aligner = StreamingAligner(params, lever_m)
        self.feed = RecordFeed(self.aligner, wheel, camera)
        self.picker = KeyframePicker(every_m)
        self.stats = OnlineStats()
        self.publish: Callable[[Sequence[Record]], object] = lambda records: None
        self._in: queue.Queue[Sequence[Record] | None] = queue.Queue(maxsize=queue_batches)
        self._slot: Keyframe | None = None
        self._scoring: deque[tuple[Keyframe, Realised]] = deque()
        self._predicted: dict[int, Keyframe] = {}
        self._cond = threading.Condition()
        self._closing = False
        self._ending = threading.Event()  # stop() was called
        self._latencies: deque[int] = deque(maxlen=50)
        self._threads: list[threading.Thread] = []
        self._seq = {"predicted": 0, "score": 0}
        self._late_run = 0
        self.closers: list[Callable[[], None]] = []  # called by stop() (the model's process)

    def describe(self) -> dict[str, Any]:
        """What every prediction record states besides its window."""
        m, p = self.model, self.params
        return {"model": m.model_id, "sampler": m.sampler, "steps": m.steps, "wheel": self.wheel,
                "lever_arm_m": self.lever_m, "d_near_m": p.d_near, "d_far_m": p.d_far}  # fmt: skip

    def specs(self) -> list[TopicSpec]:
        """The topics this adds to the log."""
        return [PREDICTED_SPEC, SCORE_SPEC]

    # recorder side ------------------------------------------------------------------------

    def start(self, publish: Callable[[Sequence[Record]], object]) -> None:
        """Start both threads; ``publish`` queues records for the writer (must not block)."""
        self.publish = publish
        for name, target in (("sov-online-align", self._align_loop), ("sov-online-model", self._model_loop)):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def tap(self, records: Sequence[Record]) -> None:
        """A batch the drivers emitted: queued without waiting (shed and counted when full)."""
        try:
            self._in.put_nowait(records)
        except queue.Full:
            self.stats.input_shed += len(records)

    def stop(self, timeout: float = 10.0) -> None:
        """End of the drive: the rest is aligned and scored, both threads end, the model is closed (idempotent).

        Never waits on the queue (a failed align thread takes nothing from it): the align thread
        ends at the end marker or once the queue is empty; each thread is waited for ``timeout``.
        """
        if self._threads:
            self._ending.set()
            with contextlib.suppress(queue.Full):
                self._in.put_nowait(None)
            for t in self._threads:
                t.join(timeout)
            if any(t.is_alive() for t in self._threads):
                log.warning("online prediction still running %.0f s after the drive ended; not waiting", timeout)
            self._threads = []
        closers, self.closers = self.closers, []
        for close in closers:
            close()

    def run_offline(self, batches: Iterable[Sequence[Record]]) -> None:
        """A logged drive, in one thread: every keyframe is predicted (latency = the model's time)."""
        self.realtime = False
        for batch in batches:
            self.process(batch)
            self._realised(self.aligner.poll())
            while self._scoring:
                self._score(*self._scoring.popleft())
        self._realised(self.aligner.poll(final=True))
        while self._scoring:
            self._score(*self._scoring.popleft())

    # align thread -------------------------------------------------------------------------

    def _align_loop(self) -> None:
        next_poll = 0
        while True:
            try:
                batch = self._in.get(timeout=0.05)
            except queue.Empty:
                if self._ending.is_set():  # everything queued before stop() is aligned
                    break
                batch = ()
            if batch is None:
                break
            try:
                self.process(batch)
                t = self.clock()
                if t >= next_poll:
                    self._realised(self.aligner.poll())
                    next_poll = t + POLL_NS
            except Exception:  # the recording goes on without the online side
                log.exception("online alignment failed; prediction stops, recording continues")
                self.stats.failure = "online alignment failed (see the log)"
                break
        try:
            self._realised(self.aligner.poll(final=True))
        finally:  # the model thread ends in any case
            with self._cond:
                self._closing = True
                self._cond.notify_all()

    def process(self, batch: Sequence[Record]) -> None:
        """Feed a batch; pick live keyframes among its camera frames and offer them to the model."""
        for key, rec in self.feed.feed(batch):
            t0 = rec.publish_time
            s, v = self.aligner.distance_ahead(t0)
            if not self.picker.pick(np.array([s]))[0]:
                continue
            self.stats.keyframes += 1
            if v < self.params.min_speed:
                self.stats.skipped_slow += 1
                continue
            label = labels_at(np.asarray(self.aligner.label_t, np.int64), self.aligner.labels, t0)[0]
            deadline = t0 + int((self.lever_m + self.params.d_near) / v * 1e9)
            kf = Keyframe(key, t0, image_data(rec.data), v, deadline, label)
            self.aligner.request(key, t0)
            if not self.realtime:  # a logged drive: every keyframe, in order
                self._predicted[key] = kf
                self._predict(kf)
                continue
            with self._cond:
                if self._slot is not None:
                    self.stats.skipped_busy += 1
                    self._predicted.pop(self._slot.key, None)
                self._slot = kf
                self._predicted[key] = kf
                self._cond.notify_all()

    def _realised(self, done: list[Realised]) -> None:
        for r in done:
            with self._cond:
                kf = self._predicted.pop(r.key, None)
                if kf is None or kf.window is None:
                    self.stats.unscored += 1  # skipped or still being predicted when the road was crossed
                    continue
                if r.window is None:
                    self.stats.rejected_reasons[r.reason] = self.stats.rejected_reasons.get(r.reason, 0) + 1
                    continue
                self._scoring.append((kf, r))
                self._cond.notify_all()

    # model thread -------------------------------------------------------------------------

    def _model_loop(self) -> None:
        while True:
            with self._cond:
                while self._slot is None and not self._scoring and not self._closing:
                    self._cond.wait(0.1)
                kf, self._slot = self._slot, None
                job = self._scoring.popleft() if kf is None and self._scoring else None
                if kf is None and job is None and self._closing:
                    return
            try:
                if kf is not None:
                    self._predict(kf)
                elif job is not None:
                    self._score(*job)
            except Exception:
                log.exception("online model failed; prediction stops, recording continues")
                self.stats.failure = "online model failed (see the log)"
                with self._cond:
                    self._slot, self._predicted = None, {}
                    self._scoring.clear()
                return

    def seed_latency(self, compute_ms: Sequence[float]) -> None:
        """Start the latency estimate from measured compute times (the warm-up)."""
        self._latencies.extend(int(ms * 1e6) for ms in compute_ms)

    def expected_latency_ns(self) -> int:
        """Median of the model's last 10 compute times (0 before the first): one slow call does not block."""
        return int(np.median(list(self._latencies)[-10:])) if self._latencies else 0

    def _predict(self, kf: Keyframe) -> None:
        late = self.clock() + self.expected_latency_ns() > kf.deadline_ns
        if self.realtime and late and self._late_run < PROBE_AFTER:
            self.stats.skipped_late += 1  # by the recent latencies it would come too late
            self._late_run += 1
            with self._cond:
                self._predicted.pop(kf.key, None)
            return
        self._late_run = 0  # (after PROBE_AFTER skips in a row one is tried, so the estimate can recover)
        started = self.clock()
        window = self.model.predict(kf.jpeg, kf.speed_mps, seed=kf.key)
        ready = self.clock()
        if self.realtime:
            kf.latency_ns = ready - kf.t0_ns
        else:  # replayed log: the time the model took, counted from t0
            kf.latency_ns = ready - started
        kf.compute_ns = ready - started
        kf.met = kf.t0_ns + kf.latency_ns <= kf.deadline_ns
        self._latencies.append(ready - started)
        self.stats.predicted(kf.latency_ns, kf.met, ready - started)
        seq = self._seq["predicted"]
        self._seq["predicted"] += 1
        self.publish([prediction_record(kf, window, self.describe(), ready if self.realtime else kf.t0_ns, seq)])
        kf.jpeg, kf.window = b"", window

    def _score(self, kf: Keyframe, r: Realised) -> None:
        assert kf.window is not None and r.window is not None
        s = self.model.score(kf.window, r.window.data)
        road = kf.label[0] or "unlabelled"
        self.stats.scored(road, s, kf.met)
        seq = self._seq["score"]
        self._seq["score"] += 1
        t = self.clock() if self.realtime else r.window.t2_ns
        self.publish([score_record(kf, r, s, self.model.model_id, t, sequence=seq)])
