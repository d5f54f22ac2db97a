"""From decoded tire frames to records: gaps, resets, clock mapping, Imu encoding.

Shared by the serial and CAN tire drivers, so both give the same guarantees. Frames are
held for ``hold_ns`` before they are stamped, so even the first samples of a drive are
mapped with a clock model that has seen a second of data. A held frame keeps the fit its
segment had when it arrived, so a segment whose fit left the clock model (a burst of
device resets inside the hold) still gets a stamp: no clock-model corner ends the stream.
Frames the clock model reports as late (behind the newest device time, or a lone jump
off it) are kept aside: when the next frame confirms that the device restarted at that
frame, it becomes the first frame of the new segment; when the next frame goes on from the
old line leaving a gap of exactly the held frame's samples, the held frame was that frame
with a corrupted counter and is put in its place (``repaired_frames``); otherwise it was
stale and is counted (``late_frames``) and left out of the accel topic (its bytes stay on
the raw topic), and the samples of the gap are counted lost.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from sovkit.clock import ClockFit, ClockModel, Observation
from sovkit.drivers.tire.adxl375 import CountScaler, TireCalibration
from sovkit.record import Record, TopicSpec, records_of
from sovkit.schemas.imu import SCHEMA as IMU_SCHEMA
from sovkit.schemas.imu import ImuCodec

MAX_GAP_LOG = 1000  # newest gaps kept in ``gap_log``; ``gap_log_dropped`` counts the older ones


@dataclass(slots=True)
class _Pending:
    host_ns: int
    segment: int
    fit: ClockFit  # the segment's fit when the frame arrived: used if the segment is gone
    dev_first_ns: float
    period_ns: float
    first_index: int
    accel: npt.NDArray[np.float64]


class TireSampleStream:
    """Turn (device-timed frames of counts) into ``/tire/<wheel>/accel`` Imu records."""

    def __init__(
        self,
        wheel: str,
        calibration: TireCalibration,
        clock: ClockModel,
        *,
        hold_ns: int = 1_000_000_000,
        nominal_period_us: int = 0,
        link_latency_ns: int = 0,
    ) -> None:
        self.topic = f"/tire/{wheel}/accel"
        self.codec = ImuCodec(f"tire_{wheel}", [CountScaler.quantisation_variance()] * 3)
        self.scale = CountScaler(calibration)
        self.clock = clock
        self.hold_ns = hold_ns
        self.nominal_period_us = nominal_period_us
        self.link_latency_ns = link_latency_ns  # known fixed transport delay, subtracted
        self._pending: deque[_Pending] = deque()
        self._last_dev_ns: int | None = None
        self._last_period_ns: float = 0
        self._index = 0  # sample counter incl. lost samples -> MCAP sequence
        self._steps: npt.NDArray[np.float64] = np.arange(0, dtype=np.float64)  # 0..n-1 of the last frame
        self.samples = 0
        self.samples_lost = 0
        self.gaps = 0
        self.resets = 0
        self.late_frames = 0  # off the line of their segment (behind it, or a lone jump): not published
        self.repaired_frames = 0  # off the line, but exactly filling the gap they left: published in place
        # the last late frame (counts, host ns, period ns), until the next frame tells whether
        # it was stale or the first frame after a device restart
        self._late_held: tuple[npt.NDArray[np.int16] | npt.NDArray[np.float64], int, float] | None = None
        self.gap_log: deque[tuple[int, int]] = deque(maxlen=MAX_GAP_LOG)  # (host ns, samples lost), newest
        self.gap_log_dropped = 0  # older gaps no longer in gap_log (``gaps`` counts them all)

    def describe(self) -> TopicSpec:
        """The accel topic."""
        return TopicSpec(self.topic, IMU_SCHEMA)

    def add(
        self,
        t_us_first: int,
        period_us: int,
        counts: npt.NDArray[np.int16] | npt.NDArray[np.float64],
        host_ns: int,
        *,
        period_ns: float | None = None,
    ) -> list[Record]:
        """One frame of ``n`` samples; returns the records that left the hold queue.

        ``period_ns``, when given, replaces ``period_us`` for a period known more finely
        than 1 µs (312.5 µs at 3200 Hz), so long gaps are still counted exactly.
        """
        n = len(counts)
        if period_ns is None:
            period_ns = (period_us or self.nominal_period_us) * 1000
        tick = self.clock.tick_ns
        span_ticks = int((n - 1) * period_ns) // tick
        obs = self.clock.observe(t_us_first * 1000 // tick + span_ticks, host_ns)
        held, self._late_held = self._late_held, None
        if obs.late:
            self.late_frames += 1
            self._late_held = (counts, host_ns, period_ns)
            return self.release(host_ns)
        if obs.restarted_at is not None and held is not None:  # the held frame began a restart
            self.late_frames -= 1
            self._append(obs.restarted_at, *held)
            obs = Observation(obs.device_ns, obs.segment, False)
        elif held is not None and not obs.reset:
            slot = self._slot_for(held, obs.device_ns - (n - 1) * period_ns)
            if slot is not None:  # only its counter was wrong: it fills the gap it left, exactly
                self.late_frames -= 1
                self.repaired_frames += 1
                self._append(Observation(slot, obs.segment, False), *held)
        self._append(obs, counts, host_ns, period_ns)
        return self.release(host_ns)

    def _slot_for(
        self, held: tuple[npt.NDArray[np.int16] | npt.NDArray[np.float64], int, float], dev_first: float
    ) -> int | None:
        """Device time of the held frame's last sample if it is exactly what is missing before ``dev_first``.

        A frame taken off the line (a corrupted counter) that arrived between two good ones
        whose gap is exactly its samples at its period was that frame: only its counter was wrong.
        """
        counts, _, period_ns = held
        if self._last_dev_ns is None or not self._last_period_ns or period_ns != self._last_period_ns:
            return None
        missing = round((dev_first - self._last_dev_ns) / period_ns) - 1
        if missing != len(counts):
            return None
        return round(self._last_dev_ns + len(counts) * period_ns)

    def _append(
        self,
        obs: Observation,
        counts: npt.NDArray[np.int16] | npt.NDArray[np.float64],
        host_ns: int,
        period_ns: float,
    ) -> None:
        """Count gaps and resets of one in-order frame and queue it for stamping."""
        n = len(counts)
        dev_first = obs.device_ns - (n - 1) * period_ns
        if obs.reset:
            self.resets += 1
        elif self._last_dev_ns is not None and self._last_period_ns:
            expected = self._last_dev_ns + self._last_period_ns
            lost = round((dev_first - expected) / self._last_period_ns)
            if lost > 0:
                self.gaps += 1
                self.samples_lost += lost
                self._index += lost
                if len(self.gap_log) == MAX_GAP_LOG:
                    self.gap_log_dropped += 1
                self.gap_log.append((host_ns, lost))
        self._last_dev_ns = obs.device_ns
        self._last_period_ns = period_ns
        fit = self.clock.fit_for(obs.segment)  # the segment of an observation is always kept
        self._pending.append(_Pending(host_ns, obs.segment, fit, dev_first, period_ns, self._index, self.scale(counts)))
        self._index += n
        self.samples += n

    def release(self, now_ns: int, *, everything: bool = False) -> list[Record]:
        """Stamp and encode the frames held longer than ``hold_ns`` (or all of them)."""
        out: list[Record] = []
        pending = self._pending
        while pending and (everything or now_ns - pending[0].host_ns >= self.hold_ns):
            p = pending.popleft()
            n = len(p.accel)
            steps = self._steps if len(self._steps) == n else np.arange(n, dtype=np.float64)
            self._steps = steps
            stamps = self.clock.stamp(p.dev_first_ns + steps * p.period_ns, p.segment, p.fit)
            if self.link_latency_ns:
                stamps -= self.link_latency_ns
            datas = self.codec.encode(stamps, p.accel)
            out += records_of(self.topic, p.host_ns, stamps.tolist(), datas, _sequences(p.first_index, n))
        return out


def _sequences(first: int, n: int) -> range | list[int]:
    """MCAP sequences of ``n`` samples from sample index ``first``: the index modulo 2**32."""
    base = first & 0xFFFFFFFF
    if base + n <= 1 << 32:
        return range(base, base + n)
    return [(first + i) & 0xFFFFFFFF for i in range(n)]
