"""The paper's figures of merit on arrays (numpy): RMSE, freq ssim (Eq. 14), Fréchet distance, P/R/F1.

The paper gives RMSE no equation number: it is the root of the mean squared error over every point.

Per-window values are returned where a figure is a mean over windows, so the bootstrap
(:mod:`sovkit.vtsyn.eval.bootstrap`) can resample them without recomputing spectra. They
build on :mod:`sovkit.vtsyn.eval.spectra` (the trainer's spectra; RMSE = its ``rmse`` =
sqrt of the mean of :func:`squared_error`).
"""

from __future__ import annotations

import contextlib
import io
import logging
import warnings
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from sovkit.vtsyn.eval.spectra import magnitude_spectrum

log = logging.getLogger(__name__)

Array = npt.NDArray[np.float64]


def squared_error(real: npt.ArrayLike, synthetic: npt.ArrayLike) -> Array:
    """Mean squared error of each window pair [N, C, L] -> [N] (m/s²)²; RMSE = sqrt(mean of these)."""
    a, b = np.asarray(real, np.float64), np.asarray(synthetic, np.float64)
    if a.shape != b.shape:
        raise ValueError(f"real {a.shape} and synthetic {b.shape} windows differ in shape")
    return np.asarray(((a - b) ** 2).reshape(len(a), -1).mean(axis=1))


def freq_ssim(real: npt.ArrayLike, synthetic: npt.ArrayLike) -> Array:
    """Cosine similarity of |rfft| per window pair, averaged over channels: [N, C, L] -> [N] in [0, 1].

    1 for identical spectra (up to a positive factor), 0 for spectra with disjoint support.
    The paper's Eq. 14 prints ``1 - cos``; its text reads higher as better, so this is ``cos`` (docs/vtsyn.md).
    Spectra are vtSyn's ``metrics.magnitude_spectrum`` (mean removed: the radial mean is the
    centripetal v²/r); the mean of these values is ``metrics.freq_similarity``.
    """
    y = magnitude_spectrum(np.asarray(real, np.float64))
    y_hat = magnitude_spectrum(np.asarray(synthetic, np.float64))
    num = (y * y_hat).sum(axis=-1)
    den = np.linalg.norm(y, axis=-1) * np.linalg.norm(y_hat, axis=-1)
    cos = np.where(den > 0, num / np.maximum(den, 1e-300), 0.0)  # [N, C]
    return np.asarray(cos.reshape(len(cos), -1).mean(axis=1))


def frechet_distance(real_features: npt.ArrayLike, synthetic_features: npt.ArrayLike) -> float:
    """FID: Fréchet distance of Gaussians fitted to two feature sets [N, D] (pytorch_fid's implementation).

    NaN when either set has fewer than two rows or the covariance product has no real square root.
    """
    from pytorch_fid.fid_score import calculate_frechet_distance
    from scipy.linalg import LinAlgWarning

    a, b = np.asarray(real_features, np.float64), np.asarray(synthetic_features, np.float64)
    if len(a) < 2 or len(b) < 2:
        return float("nan")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # scipy's sqrtm(disp=...) inside pytorch_fid
        warnings.simplefilter("ignore", LinAlgWarning)  # rank-deficient covariances of small sets
        warnings.simplefilter("ignore", RuntimeWarning)  # sqrtm's error estimate of an all-zero product
        said = io.StringIO()  # pytorch_fid prints its singular-product notice to stdout (`--json` must stay JSON)
        try:
            with contextlib.redirect_stdout(said):
                d = calculate_frechet_distance(a.mean(0), np.cov(a, rowvar=False), b.mean(0), np.cov(b, rowvar=False))
        except ValueError:  # imaginary component: ill-conditioned covariances (tiny sets)
            return float("nan")
        finally:
            if said.getvalue().strip():
                log.info("pytorch_fid: %s", " ".join(said.getvalue().split()))
    return float(d)


def confusion(y_true: Sequence[int] | npt.NDArray[np.int64], y_pred: Sequence[int] | npt.NDArray[np.int64],
              n_classes: int) -> npt.NDArray[np.int64]:  # fmt: skip
    """[n_classes, n_classes] counts, rows = true class, columns = predicted class."""
    m = np.zeros((n_classes, n_classes), dtype=np.int64)
    np.add.at(m, (np.asarray(y_true, np.int64), np.asarray(y_pred, np.int64)), 1)
    return m


def classification_scores(cm: npt.NDArray[np.int64]) -> dict[str, float]:
    """Accuracy and precision/recall/F1, support-weighted and macro, from a confusion matrix.

    The averages run over the classes that occur in the truth or the predictions (scikit-learn's
    default ``labels``); a class never predicted has precision 0, one never true recall 0.
    """
    m = np.asarray(cm, np.float64)
    tp, support, predicted = np.diag(m), m.sum(axis=1), m.sum(axis=0)
    n = support.sum()
    precision = np.divide(tp, predicted, out=np.zeros_like(tp), where=predicted > 0)
    recall = np.divide(tp, support, out=np.zeros_like(tp), where=support > 0)
    pr = precision + recall
    f1 = np.divide(2 * precision * recall, pr, out=np.zeros_like(tp), where=pr > 0)
    present = (support > 0) | (predicted > 0)
    w = support[present] / max(n, 1.0)
    out = {"accuracy": float(tp.sum() / n) if n else float("nan")}
    for name, v in (("precision", precision), ("recall", recall), ("f1", f1)):
        out[name] = float((v[present] * w).sum()) if n else float("nan")
        out[f"{name}_macro"] = float(v[present].mean()) if present.any() else float("nan")
    return out
