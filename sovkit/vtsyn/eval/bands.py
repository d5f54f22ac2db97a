"""Road band power and a fast road classifier on it (numpy): does a window carry its road (issue 28)?

At one speed every window shares the level v²/r and the patch pulse; what the road adds is
power above the wheel harmonics' floor. ``BandClassifier``: nearest centroid on standardised
log band powers (3 channels x log-spaced rfft bands), fitted on real windows.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

F = npt.NDArray[np.float64]


def band_power(windows: npt.NDArray[np.float32], lo: int, hi: int) -> F:
    """[N, 3, L] -> [N, 3]: mean-removed rfft power in bins ``lo``..``hi`` (exclusive), / L."""
    w = np.asarray(windows, dtype=np.float64)
    spec = np.abs(np.fft.rfft(w - w.mean(-1, keepdims=True), axis=-1)) ** 2 / w.shape[-1]
    return np.asarray(spec[..., lo:hi].sum(-1))


def band_edges(length: int, bands: int = 6) -> list[int]:
    """Log-spaced rfft bin edges from 1/100 of the bins (above the wheel's first harmonics' floor) to Nyquist."""
    top = length // 2 + 1
    return sorted({int(np.round(e)) for e in np.geomspace(max(2, top / 50), top, bands + 1)})


class BandClassifier:
    """Nearest centroid on standardised log band powers, fitted on (real) windows and their labels."""

    def __init__(self, windows: npt.NDArray[np.float32], labels: Sequence[str], bands: int = 6) -> None:
        self.edges = band_edges(windows.shape[-1], bands)
        f = self.features(windows)
        self.mu, self.sd = f.mean(0), f.std(0) + 1e-9
        y = np.asarray(labels)
        self.classes = sorted(set(labels))
        self.centroids = np.stack([((f[y == c] - self.mu) / self.sd).mean(0) for c in self.classes])

    def features(self, windows: npt.NDArray[np.float32]) -> F:
        pairs = zip(self.edges[:-1], self.edges[1:], strict=True)
        return np.log(np.concatenate([band_power(windows, a, b) for a, b in pairs], axis=1) + 1e-6)

    def predict(self, windows: npt.NDArray[np.float32]) -> list[str]:
        z = (self.features(windows) - self.mu) / self.sd
        return [self.classes[i] for i in ((z[:, None] - self.centroids[None]) ** 2).sum(-1).argmin(1)]

    def accuracy(self, windows: npt.NDArray[np.float32], labels: Sequence[str]) -> dict[str, float]:
        """Per label and ``all``: share of windows given their own label."""
        pred, y = np.asarray(self.predict(windows)), np.asarray(labels)
        out = {c: float((pred[y == c] == c).mean()) for c in self.classes if (y == c).any()}
        return {**out, "all": float((pred == y).mean())}
