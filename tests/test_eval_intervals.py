"""Intervals that resample whole units (road stretches) and a FID interval that holds its point."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from sovkit.vtsyn.eval.bootstrap import bootstrap, half_sampling, mean_of, units_of
from sovkit.vtsyn.eval.compute import table_three, table_two
from sovkit.vtsyn.eval.scores import frechet_distance


def _fid(a: np.ndarray, b: np.ndarray) -> Callable[[np.ndarray], float]:
    return lambda i: frechet_distance(a[i], b[i])


def test_fid_interval_of_one_gaussian_contains_the_point() -> None:
    """Resampling with replacement duplicates rows and raises FID: [24.4, 30.0] around a point of 15.0."""
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(150, 64)), rng.normal(size=(150, 64))
    est = half_sampling(_fid(a, b), 150, resamples=60)
    assert est.low <= est.value <= est.high
    assert est.value == pytest.approx(14.98, abs=0.01)
    assert 0.5 < est.high - est.low < 6.0  # the point's spread over fresh draws of both sets: sd ~0.45
    wrong = bootstrap(_fid(a, b), 150, resamples=20)  # the old interval: above its own point
    assert wrong.low > wrong.value


def test_table_two_fid_interval_contains_the_point() -> None:
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(150, 64)), rng.normal(size=(150, 64))
    w = rng.normal(size=(150, 3, 16)).astype(np.float32)
    roads = ["asphalt"] * 150
    for units in (None, np.arange(150) // 5):
        fid = table_two(w, w, a, b, roads, resamples=30, units=units)["all"]["fid"]
        assert fid["low"] <= fid["value"] <= fid["high"], (units, fid)
    assert fid["units"] == 30


def test_fid_half_sampling_width_matches_fresh_draws_of_a_real_difference() -> None:
    """With a true distance (the usual case) the interval's width is that of the FID over new data."""
    rng = np.random.default_rng(1)
    n, d = 300, 8
    mix = np.eye(d) + rng.normal(size=(d, d)) / 4

    def draw() -> tuple[np.ndarray, np.ndarray]:
        return rng.normal(size=(n, d)), rng.normal(size=(n, d)) @ mix + 0.3

    fresh = np.array([frechet_distance(*draw()) for _ in range(150)])
    a, b = draw()
    est = half_sampling(_fid(a, b), n, resamples=150)
    width = np.subtract(*np.percentile(fresh, [97.5, 2.5]))
    assert est.low <= est.value <= est.high
    assert 0.6 * width < est.high - est.low < 1.8 * width


def _overlapping_windows(seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Window means of an AR(1) series (correlation length 100 samples) cut into windows of 200
    samples every 20 (90 % overlap, like 19.4 m windows every 2 m), grouped in 40 segments."""
    rng = np.random.default_rng(seed)
    x = np.zeros(40_200)
    e = rng.normal(size=len(x))
    for t in range(1, len(x)):
        x[t] = 0.99 * x[t - 1] + e[t]
    starts = np.arange(0, len(x) - 200 + 1, 20)[:2000]
    c = np.cumsum(np.concatenate([[0.0], x]))
    means = (c[starts + 200] - c[starts]) / 200
    return means, starts // 1000  # 50 windows per segment


def test_unit_bootstrap_of_overlapping_windows_is_wider_and_honest() -> None:
    means, seg = _overlapping_windows(0)
    by_window = bootstrap(mean_of(means), len(means), resamples=400)
    by_unit = bootstrap(mean_of(means), len(means), units=seg, resamples=400)
    assert by_unit.units == 40 and by_window.units == len(means)
    w_window, w_unit = by_window.high - by_window.low, by_unit.high - by_unit.low
    assert w_unit > 3 * w_window
    # the spread of the mean over independent series: the unit interval has it, the window one not
    truth = np.array([_overlapping_windows(s)[0].mean() for s in range(1, 31)])
    true_width = 2 * 1.96 * truth.std()
    assert 0.5 * true_width < w_unit < 2.0 * true_width
    assert w_window < 0.4 * true_width


def test_one_unit_per_window_is_the_plain_bootstrap() -> None:
    rng = np.random.default_rng(3)
    v = rng.exponential(size=300)
    plain = bootstrap(mean_of(v), 300, resamples=200, seed=5)
    assert bootstrap(mean_of(v), 300, units=np.arange(300), resamples=200, seed=5) == plain  # the same draws
    labels = rng.permutation(300) * 7 + 11  # any distinct ids: the same distribution
    other = bootstrap(mean_of(v), 300, units=labels, resamples=2000, seed=6)
    wide = bootstrap(mean_of(v), 300, resamples=2000, seed=7)
    assert other.low == pytest.approx(wide.low, abs=0.02) and other.high == pytest.approx(wide.high, abs=0.02)


def test_units_of_unequal_size() -> None:
    sizes = [1, 3, 10, 2, 40, 7, 5, 12]
    units = np.repeat(np.arange(len(sizes)) * 3, sizes)  # non-contiguous ids, unequal sizes
    rng = np.random.default_rng(4)
    units = units[rng.permutation(len(units))]  # windows of one unit need not be adjacent
    v = rng.normal(size=len(units)) + units  # units differ in level
    seen: list[int] = []

    def stat(i: np.ndarray) -> float:
        u = units[i]
        for k in np.unique(u):  # whole units only, each drawn a whole number of times
            assert (u == k).sum() % (units == k).sum() == 0
        seen.append(len(i))
        return float(v[i].mean())

    est = bootstrap(stat, len(units), units=units, resamples=50)
    assert est.units == len(sizes) and est.n == len(units) and est.low <= est.high
    assert len(set(seen[1:])) > 1  # resample sizes vary with the units drawn
    half = half_sampling(stat, len(units), units=units, resamples=50)
    assert half.low <= half.value <= half.high
    one = bootstrap(stat, len(units), units=np.zeros(len(units)), resamples=20)
    assert math.isnan(one.low) and one.units == 1  # one unit: no spread can be seen
    with pytest.raises(ValueError, match="one unit id per window"):
        bootstrap(stat, len(units), units=units[:-1])


def test_units_of_rows_are_log_segment_pairs() -> None:
    rows = [
        {"source": "a.mcap", "source_sha256": "aa", "segment": 0, "s0_m": 10.0},
        {"source": "a.mcap", "source_sha256": "aa", "segment": 1, "s0_m": 210.0},
        {"source": "b.mcap", "source_sha256": "bb", "segment": 0, "s0_m": 20.0},
        {"source": "a.mcap", "source_sha256": "aa", "segment": 0, "s0_m": 12.0},
        {"source": "c.mcap", "segment": 0, "s0_m": 450.0},
    ]
    assert units_of(rows).tolist() == [0, 1, 2, 0, 3]
    assert units_of(rows, segment_m=100.0).tolist() == [0, 1, 2, 0, 3]
    assert units_of(rows, segment_m=1000.0).tolist() == [0, 0, 1, 0, 2]  # a drive-split set cut by s0


def test_table_three_passes_units() -> None:
    rng = np.random.default_rng(5)
    y = rng.integers(0, 3, 200)
    pred = np.where(rng.random(200) < 0.7, y, rng.integers(0, 3, 200))
    units = np.arange(200) // 20
    plain = table_three(y, pred, ["a", "b", "c"], resamples=50)
    clustered = table_three(y, pred, ["a", "b", "c"], resamples=50, units=units)
    assert clustered["accuracy"]["value"] == plain["accuracy"]["value"]
    assert clustered["accuracy"]["units"] == 10 and plain["accuracy"]["units"] == 200
    assert clustered["accuracy"] != plain["accuracy"]


def test_fid_interval_never_goes_below_zero_with_few_units() -> None:
    """With few units the half-sample spread can exceed the point: a distance's interval stops at 0."""
    from sovkit.vtsyn.eval.bootstrap import half_sampling

    per_unit = {0: 0.5, 1: 50.0, 2: 100.0}  # a distance on each unit alone; 10 on all of them
    units = np.repeat([0, 1, 2], 10)

    def distance(idx: np.ndarray) -> float:
        seen = set(units[idx].tolist())
        return 10.0 if len(seen) > 1 else per_unit[seen.pop()]

    raw = half_sampling(distance, 30, units=units, resamples=200)
    assert raw.low < 0 <= raw.value  # the shifted half-sample interval alone
    clipped = half_sampling(distance, 30, units=units, resamples=200, floor=0.0)
    assert clipped.low == 0.0 and clipped.high == raw.high and clipped.value == 10.0
