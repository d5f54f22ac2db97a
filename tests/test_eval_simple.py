"""The simple baselines of the evaluation (issue 29, item 6): retrieval, the class mean, the shuffled control."""

from __future__ import annotations

import numpy as np

from sovkit.vtsyn.eval.samples_io import Samples
from sovkit.vtsyn.eval.simple import class_mean, nearest_neighbour, permutation


def samples(n: int, seed: int = 0) -> Samples:
    rng = np.random.default_rng(seed)
    roads = ["asphalt", "muddy"]
    rows = [{"id": i, "road_type": roads[i % 2], "source": f"d{i // 10}.mcap", "s0_m": 2.0 * (i % 10)}
            for i in range(n)]  # fmt: skip
    w = rng.normal(size=(n, 3, 16)).astype(np.float32) + np.asarray([0.0, 5.0])[np.arange(n) % 2][:, None, None]
    return Samples(w.astype(np.float32), rows)


def test_class_mean_is_the_mean_train_window_of_the_true_road_type() -> None:
    train = samples(40)
    rows = [{"id": 100, "road_type": "muddy"}, {"id": 101, "road_type": "asphalt"}, {"id": 102, "road_type": "ice"}]
    out = class_mean(train, rows)
    np.testing.assert_allclose(out.windows[0], train.windows[1::2].mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(out.windows[1], train.windows[0::2].mean(axis=0), rtol=1e-6)
    assert not out.windows[2].any() and [r["model"] for r in out.rows] == ["class-mean"] * 3


def test_nearest_neighbour_returns_the_window_of_the_nearest_image() -> None:
    train = samples(40)
    feats = np.random.default_rng(1).normal(size=(40, 8)).astype(np.float32)
    query = feats[[7, 23]] + 0.01  # images nearly those of train pairs 7 and 23
    out = nearest_neighbour(train, feats, [{"id": 1}, {"id": 2}], query)
    np.testing.assert_array_equal(out.windows, train.windows[[7, 23]])


def test_nearest_neighbour_on_the_train_split_leaves_out_overlapping_windows() -> None:
    train = samples(40)
    feats = np.random.default_rng(1).normal(size=(40, 8)).astype(np.float32)
    out = nearest_neighbour(train, feats, train.rows, feats, leave_out_m=5.0)
    picked = [next(j for j in range(40) if np.array_equal(w, train.windows[j])) for w in out.windows]
    for i, j in enumerate(picked):
        same_drive = train.rows[i]["source"] == train.rows[j]["source"]
        assert not (same_drive and abs(train.rows[i]["s0_m"] - train.rows[j]["s0_m"]) < 5.0), (i, j)
    without = nearest_neighbour(train, feats, train.rows, feats)
    np.testing.assert_array_equal(without.windows, train.windows)  # without the rule each finds itself


def test_the_shuffle_is_a_seeded_derangement() -> None:
    for n in (2, 3, 10, 301):
        p = permutation(n, 0)
        assert sorted(p.tolist()) == list(range(n)) and not (p == np.arange(n)).any()
    assert (permutation(50, 1) == permutation(50, 1)).all() and (permutation(50, 1) != permutation(50, 2)).any()
