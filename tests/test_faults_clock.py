"""Issue 11, faults 1, 3, 4 and 5 in the clock model, and a fuzz test of its corners."""

from __future__ import annotations

import sys
import threading
from collections.abc import Iterator

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sovkit.clock import MAX_DRIFT, ClockModel

HOST0 = 1_700_000_000_000_000_000
MS = 1_000_000


def test_fits_of_a_burst_of_resets_stay_while_their_frames_are_held() -> None:
    model = ClockModel()
    for i in range(100):
        model.observe(5_000_000 + i * 10_000, HOST0 + i * 10 * MS)
    first = model.segment
    for k in range(10):  # ten reboots within 0.5 s, each far from the last counter
        model.observe(1_000_000_000 * (k + 2), HOST0 + (1000 + 50 * k) * MS)
    assert model.resets == 10
    assert model.fit_for(first).host_ref == HOST0  # still there for the frames held from it


def test_late_observation_is_not_in_the_fit_and_two_in_a_row_are_a_reset() -> None:
    model = ClockModel()
    for i in range(300):  # 3 s at 100 Hz
        model.observe(i * 10_000, HOST0 + i * 10 * MS + 100_000)
    before = model.fit
    late = model.observe(300 * 10_000 - 1_000_000, HOST0 + 300 * 10 * MS)  # 1 s behind: accepted latency before
    assert late.late and not late.reset and model.fit == before and model.late == 1
    ok = model.observe(301 * 10_000, HOST0 + 301 * 10 * MS + 100_000)
    assert not ok.late and not ok.reset and ok.device_ns == 3_010_000_000
    # a counter 1.5 s back that goes on from there: a device restart, confirmed by the next frame
    assert model.observe(1_500_000, HOST0 + 302 * 10 * MS).late
    again = model.observe(1_510_000, HOST0 + 303 * 10 * MS)
    # the restart began at the first of the two: it opens the new segment (not late after
    # all), and this one follows it inside that segment, 10 ms later
    head = again.restarted_at
    assert head is not None and head.reset and head.device_ns == 0
    assert not again.reset and again.segment == head.segment and again.device_ns == 10_000_000
    assert model.resets == 1 and model.late == 1


@pytest.mark.parametrize(
    ("first_ms", "second_ms"),
    [(-0.5, 0.5), (0.5, 1.0), (-0.5, -0.2)],
    ids=["late-then-past-the-limit", "both-past-the-limit", "both-late"],
)
def test_a_restart_right_at_the_latency_limit_keeps_its_first_frame(first_ms: float, second_ms: float) -> None:
    """Seen idle (stress pass 12): a counter that restarts 2 s back (= max_latency_ns) put its first
    frame 0.3 ms on the late side of the limit and the next past it, so the next was the reset
    and the first was dropped as stale. Wherever jitter puts the two, the first opens the segment."""
    model = ClockModel()
    for i in range(200):  # 2 s at 100 Hz, 0.1 ms latency
        model.observe(i * 10_000, HOST0 + i * 10 * MS + 100_000)
    limit = model.max_latency_ns
    # the device restarts its counter at 0: the frames at 8 ms and 18 ms of the new count
    first = model.observe(8_000, HOST0 + 8 * MS + 100_000 + limit + int(first_ms * MS))
    second = model.observe(18_000, HOST0 + 18 * MS + 100_000 + limit + int(second_ms * MS))
    head = first if first.reset else second.restarted_at
    assert head is not None and head.reset and head.device_ns == 0, (first, second)
    assert not second.reset and second.segment == head.segment and second.device_ns == 10 * MS
    assert model.resets == 1 and model.late == 0


def test_with_confirm_resets_a_lone_jump_is_late_and_a_real_restart_keeps_its_first_frame() -> None:
    model = ClockModel(confirm_resets=True)
    for i in range(300):  # 3 s at 100 Hz
        model.observe(i * 10_000, HOST0 + i * 10 * MS + 100_000)
    before = model.fit
    for wild in (1_865_879_633, 300 * 10_000 + 50_000):  # a garbage counter; one 50 ms ahead
        lone = model.observe(wild, HOST0 + 300 * 10 * MS + 100_000)
        assert lone.late and not lone.reset and model.fit == before
        ok = model.observe(301 * 10_000, HOST0 + 301 * 10 * MS + 100_000)  # the line goes on
        assert not ok.late and not ok.reset and ok.restarted_at is None and ok.device_ns == 3_010_000_000
    assert model.resets == 0 and model.late == 2
    # a counter that jumps and goes on from there: a restart, at the first of the two
    first = model.observe(5_000_000_000, HOST0 + 302 * 10 * MS)
    assert first.late and not first.reset
    again = model.observe(5_000_010_000, HOST0 + 303 * 10 * MS)
    head = again.restarted_at
    assert head is not None and head.reset and head.device_ns == 0
    assert not again.reset and again.segment == head.segment and again.device_ns == 10 * MS
    assert model.resets == 1 and model.late == 2
    # without it (GNSS epochs hold nothing), a jump is a reset at once
    plain = ClockModel()
    for i in range(300):
        plain.observe(i * 10_000, HOST0 + i * 10 * MS + 100_000)
    assert plain.observe(1_865_879_633, HOST0 + 300 * 10 * MS).reset


def test_u16_counter_through_a_one_second_host_stall() -> None:
    model = ClockModel(tick_ns=10_000, wrap_ticks=1 << 16)
    t = 0
    for i in range(1000):  # 2 s at 500 Hz
        t = i * 2 * MS
        model.observe((t // 10_000) % (1 << 16), HOST0 + t + 100_000)
    stall_end = HOST0 + t + 1000 * MS
    for j in range(1, 600):  # the 1 s backlog, then live frames
        dev = t + j * 2 * MS
        obs = model.observe((dev // 10_000) % (1 << 16), max(stall_end, HOST0 + dev + 100_000))
        assert not obs.reset and obs.device_ns == dev
    assert model.stalls > 0 and model.resets == 0


def test_u16_counter_through_a_half_second_stall_that_also_lost_a_frame() -> None:
    """Seen under load: a 510 ms reader stall with one frame dropped was read as a wrap more, then a reset."""
    model = ClockModel(tick_ns=10_000, wrap_ticks=1 << 16)
    stream = []
    for i in range(600):  # 1.2 s at 500 Hz, 0.1-0.3 ms latency
        t = i * 2 * MS
        stream.append(model.observe((t // 10_000) % (1 << 16), HOST0 + t + 100_000 + (i % 3) * 100_000))
    t_last = 599 * 2 * MS
    stall_end = HOST0 + t_last + 510 * MS
    for lost in (1, 3):  # frames 600 (and 601, 602 in the second stall) never arrive
        first = t_last + (lost + 1) * 2 * MS
        for j in range(100):  # the backlog after the stall, then live frames
            dev = first + j * 2 * MS
            obs = model.observe((dev // 10_000) % (1 << 16), max(stall_end, HOST0 + dev + 100_000))
            assert not obs.reset and obs.device_ns == dev, (lost, j)
        t_last = first + 99 * 2 * MS
        stall_end = HOST0 + t_last + 560 * MS
    assert model.resets == 0 and model.stalls > 0
    # a real reset still is one: a counter far from any whole number of steps
    t = t_last + 2 * MS
    assert model.observe(((t // 10_000) + 20_017) % (1 << 16), HOST0 + t + 100_000).reset


def test_u16_counter_after_a_stall_whose_backlog_overflowed() -> None:
    """A 500 ms stall whose buffer kept only its first 100 ms: the backlog arrives at once, then
    a frame 402 ms of device time later but 2 ms of host time after the backlog. The host's
    time since the last frame (the old hint) rounded that to one wrap back: late twice, a reset."""
    model = ClockModel(tick_ns=10_000, wrap_ticks=1 << 16)
    for i in range(600):  # 1.2 s at 500 Hz
        t = i * 2 * MS
        model.observe((t // 10_000) % (1 << 16), HOST0 + t + 100_000)
    t0 = 599 * 2 * MS
    for j in range(1, 51):  # the first 100 ms of the stall, delivered when it ends
        dev = t0 + j * 2 * MS
        assert not model.observe((dev // 10_000) % (1 << 16), HOST0 + t0 + 500 * MS).reset
    for j in range(251, 400):  # 200 frames lost in the full buffer, then live frames
        dev = t0 + j * 2 * MS
        obs = model.observe((dev // 10_000) % (1 << 16), HOST0 + dev + 100_000)
        assert not obs.reset and not obs.late and obs.device_ns == dev, j
    assert model.resets == 0 and model.late == 0


def test_segment_and_fit_are_consistent_for_a_reader_thread() -> None:
    """stats() reads ``fit`` from the recorder thread while the reader thread resets the model."""
    model = ClockModel()
    errors: list[BaseException] = []
    done = threading.Event()

    def read() -> None:
        while not done.is_set():
            try:
                _ = model.fit.drift
            except BaseException as exc:
                errors.append(exc)
                return

    model.observe(0, HOST0)
    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    reader = threading.Thread(target=read)
    reader.start()
    try:
        for i in range(1, 8_000):  # every observation a reset (the old code failed within ~1 500)
            model.observe((i % 2) * 4_000_000_000, HOST0 + i * MS)
    finally:
        done.set()
        reader.join()
        sys.setswitchinterval(old)
    assert not errors, errors[0]


# fuzz ---------------------------------------------------------------------------------

COUNTERS = {"u32-us": (1000, 1 << 32), "u16-10us": (10_000, 1 << 16), "utc-ns": (1, None)}
EVENT = st.one_of(
    st.tuples(st.just("run"), st.integers(1, 200), st.integers(1, 20)),  # frames, step ms
    st.tuples(st.just("stall"), st.integers(100, 3000), st.integers(0, 0)),  # ms held back
    st.tuples(st.just("gap"), st.integers(100, 5000), st.integers(0, 0)),  # ms of frames lost
    st.tuples(st.just("reset"), st.integers(0, 1 << 32), st.integers(0, 0)),  # new counter
    st.tuples(st.just("late"), st.integers(1, 2500), st.integers(0, 0)),  # ms behind the newest
    st.tuples(st.just("garbage"), st.integers(0, 1 << 32), st.integers(0, 0)),  # one random counter
)


def events(seq: list[tuple[str, int, int]], tick: int, wrap: int | None, seed: int) -> Iterator[tuple[int, int, int]]:
    """(raw counter, host receive ns, true host ns) of a device that meets ``seq``, then a clean stretch."""
    rng = np.random.default_rng(seed)
    dev, host, base = 0, HOST0, 0  # device ns since its counter's zero, host ns of dev, counter base ticks

    def raw(d: int) -> int:
        r = base + d // tick
        return r % wrap if wrap else r

    for kind, a, b in seq:
        if kind == "run":
            for _ in range(a):
                dev += b * MS
                host += b * MS
                yield raw(dev), host + int(rng.uniform(50_000, 3 * MS)), host
        elif kind == "stall":
            end = host + a * MS
            while host < end:
                dev += 2 * MS
                host += 2 * MS
                yield raw(dev), end, host
        elif kind == "gap":
            dev += a * MS
            host += a * MS
        elif kind == "reset":
            base, dev = a, 0
            host += 5 * MS
        elif kind == "late":
            yield raw(max(0, dev - a * MS)), host + MS, host - a * MS
        else:
            yield a % wrap if wrap else a, host + MS, host
    # a clean stretch: 40 s at 100 Hz, 50 µs..2 ms latency
    for _ in range(4000):
        dev += 10 * MS
        host += 10 * MS
        yield raw(dev), host + int(rng.uniform(50_000, 2 * MS)), host


@pytest.mark.parametrize("counter", list(COUNTERS))
@settings(max_examples=20, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seq=st.lists(EVENT, max_size=12), seed=st.integers(0, 1000))
def test_fuzz_never_raises_monotone_and_converges(counter: str, seq: list[tuple[str, int, int]], seed: int) -> None:
    tick, wrap = COUNTERS[counter]
    model = ClockModel(tick_ns=tick, wrap_ticks=wrap)
    pairs = list(events(seq, tick, wrap, seed))
    clean_from = len(pairs) - 4000
    last: dict[int, tuple[int, int]] = {}  # segment -> (device ns, stamp)
    resets_in_clean = 0
    errors = []
    for i, (raw, host, true) in enumerate(pairs):
        obs = model.observe(raw, host)  # never raises
        fit = model.fit_for(obs.segment)
        assert abs(fit.drift) <= MAX_DRIFT
        if i >= clean_from and obs.reset:
            resets_in_clean += 1
        if obs.late:
            continue
        stamp = int(model.stamp([obs.device_ns], obs.segment, fit)[0])
        prev = last.get(obs.segment)
        if prev is not None:
            assert obs.device_ns >= prev[0], "device time went back inside a segment"
            assert stamp >= prev[1], "stamp went back inside a segment"
        last[obs.segment] = (obs.device_ns, stamp)
        if i >= len(pairs) - 500:
            errors.append(stamp - true)
    # the clean stretch: at most the one reset that enters it, then the last 5 s are on the truth
    assert resets_in_clean <= 1
    err = np.abs(np.array(errors))
    assert len(err) == 500 and err.max() < 500_000, f"max error {err.max() / 1e3:.0f} µs"
