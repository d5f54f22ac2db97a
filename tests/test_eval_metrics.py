"""Evaluation metrics against independent computations on hand-made arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sovkit.vtsyn.eval import spectra as metrics
from sovkit.vtsyn.eval.bootstrap import bootstrap, mean_of
from sovkit.vtsyn.eval.scores import classification_scores, confusion, frechet_distance, freq_ssim, squared_error


def test_rmse_is_eq10_and_the_trainers_rmse() -> None:
    real = np.zeros((2, 3, 4), np.float32)
    syn = real.copy()
    syn[0] += 2.0  # window 0: error 2 everywhere; window 1: none
    se = squared_error(real, syn)
    assert se.tolist() == [4.0, 0.0]
    assert math.sqrt(se.mean()) == pytest.approx(math.sqrt(2.0))  # sqrt(1/n sum (x - x_hat)^2), n = 24 points
    assert math.sqrt(se.mean()) == pytest.approx(metrics.rmse(real, syn))
    with pytest.raises(ValueError, match="differ in shape"):
        squared_error(real, syn[:, :2])


def test_freq_ssim_identical_orthogonal_and_the_trainers_mean() -> None:
    n = np.arange(64)
    a = np.sin(2 * np.pi * 4 * n / 64)  # one rfft bin (4)
    b = np.sin(2 * np.pi * 9 * n / 64)  # another bin (9): disjoint spectra
    win_a = np.stack([a, a, a])[None] + 100.0  # a mean (centripetal) does not count
    win_b = np.stack([b, b, b])[None]
    assert freq_ssim(win_a, win_a) == pytest.approx([1.0])
    assert freq_ssim(win_a, 3.0 * win_a) == pytest.approx([1.0])  # a positive factor leaves the shape
    assert freq_ssim(win_a, win_b) == pytest.approx([0.0], abs=1e-9)
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(5, 3, 50)), rng.normal(size=(5, 3, 50))
    manual = []
    for i in range(5):
        per_channel = []
        for c in range(3):
            p = np.abs(np.fft.rfft(x[i, c] - x[i, c].mean()))
            q = np.abs(np.fft.rfft(y[i, c] - y[i, c].mean()))
            per_channel.append(p @ q / (np.linalg.norm(p) * np.linalg.norm(q)))
        manual.append(np.mean(per_channel))
    assert freq_ssim(x, y) == pytest.approx(manual)
    assert freq_ssim(x, y).mean() == pytest.approx(metrics.freq_similarity(x, y))


def test_frechet_distance_of_two_gaussians_closed_form() -> None:
    # N(m1, s1^2 I) and N(m2, s2^2 I) in d dims: |m1 - m2|^2 + d (s1 - s2)^2
    rng = np.random.default_rng(1)
    d, n = 4, 200_000
    m1, m2, s1, s2 = np.zeros(d), np.full(d, 0.5), 1.0, 2.0
    a = m1 + s1 * rng.standard_normal((n, d))
    b = m2 + s2 * rng.standard_normal((n, d))
    expected = float(np.sum((m1 - m2) ** 2) + d * (s1 - s2) ** 2)  # 1 + 4 = 5
    assert frechet_distance(a, b) == pytest.approx(expected, rel=0.02)
    assert frechet_distance(a, a) == pytest.approx(0.0, abs=1e-6)
    assert math.isnan(frechet_distance(a[:1], b))


def test_frechet_distance_of_singular_sets_prints_nothing(capsys: pytest.CaptureFixture[str]) -> None:
    """pytorch_fid prints a notice to stdout when the covariance product is singular; `sov evaluate --json`
    writes JSON to stdout, so the notice goes to the log (a JSONDecodeError in test_eval_e2e once)."""
    # rank-deficient covariances whose product has no finite square root (pytorch_fid then adds eps)
    a = np.array([[1.0, -3.0, 1.0, 0.0], [0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]])
    b = np.array([[1.0, 0.0, -1.0, -1.0], [-1.0, 0.0, 0.0, -1.0], [-2.0, 0.0, 2.0, 0.0]])
    assert frechet_distance(a, b) == pytest.approx(10.44, abs=0.01)
    assert capsys.readouterr().out == ""


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_precision_recall_f1_match_scikit_learn(seed: int) -> None:
    from sklearn.metrics import accuracy_score, precision_recall_fscore_support

    rng = np.random.default_rng(seed)
    y_true = rng.integers(0, 4, 120)
    y_pred = np.where(rng.random(120) < 0.6, y_true, rng.integers(0, 5, 120))  # class 4 only ever predicted
    y_true[y_true == 3] = 2  # class 3 never true, never predicted
    y_pred[y_pred == 3] = 2
    s = classification_scores(confusion(y_true, y_pred, 5))
    assert s["accuracy"] == pytest.approx(accuracy_score(y_true, y_pred))
    for avg, suffix in (("weighted", ""), ("macro", "_macro")):
        p, r, f, _ = precision_recall_fscore_support(y_true, y_pred, average=avg, zero_division=0)
        assert (s[f"precision{suffix}"], s[f"recall{suffix}"], s[f"f1{suffix}"]) == pytest.approx((p, r, f))
    assert s["recall"] == pytest.approx(s["accuracy"])  # the paper's R = acc: support-weighted


def test_bootstrap_interval_covers_the_value_and_separates_different_means() -> None:
    rng = np.random.default_rng(2)
    low, high = rng.normal(0.0, 1.0, 400), rng.normal(1.0, 1.0, 400)
    a, b = bootstrap(mean_of(low), 400, resamples=300), bootstrap(mean_of(high), 400, resamples=300)
    assert a.low < a.value < a.high and a.high - a.low == pytest.approx(2 * 1.96 / 20, rel=0.25)
    assert not a.overlaps(b)
    same = bootstrap(mean_of(rng.normal(0.0, 1.0, 400)), 400, resamples=300)
    assert a.overlaps(same)
    assert math.isnan(bootstrap(mean_of(low), 0).value)
