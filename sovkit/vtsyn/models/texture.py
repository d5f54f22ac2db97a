"""What the VAE's mean decoder drops: the road texture, as image-conditioned coloured noise (numpy).

A VAE decoder is a Gaussian likelihood p(x | z) = N(dec(z), Σ); vtSyn outputs its mean, and
an MSE-trained decoder with a latent 8x shorter than the window regresses the road's fine
texture (above the latent's Nyquist) to zero (issue 28: its reconstructions lose 80-90 % of
the road band). ``Texture`` models the reconstruction error per channel and log-spaced rfft
band as noise whose log band power is a ridge regression on the condition feature and speed,
fitted on the training pairs; sampling draws it with random phases (Σ diagonal in frequency).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt

F64 = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]


def edges(length: int, bands: int = 16) -> list[int]:
    """Log-spaced rfft bin edges 1 .. L/2+1 (bin 0, the mean, is left alone)."""
    top = length // 2 + 1
    return sorted({int(np.round(e)) for e in np.geomspace(1, top, bands + 1)})


def band_log_power(x: F32, cuts: list[int]) -> F64:
    """[N, 3, L] -> [N, 3, B]: log of the mean |rfft|² / L per bin of each band."""
    spec = np.abs(np.fft.rfft(np.asarray(x, np.float64), axis=-1)) ** 2 / x.shape[-1]
    bands = [spec[..., a:b].mean(-1) for a, b in itertools.pairwise(cuts)]
    return np.asarray(np.log(np.stack(bands, -1) + 1e-12), dtype=np.float64)


@dataclass
class Texture:
    """Ridge map [feature, speed] -> log band power of the reconstruction error, plus its residual variance."""

    cuts: list[int]
    mu: F64  # [D] input standardisation
    sd: F64
    weight: F64  # [D, 3 * B]
    bias: F64  # [3 * B]
    spread: F64  # [3 * B] variance of the fit's residual (mean of exp(log power) correction)

    @classmethod
    def fit(cls, features: F64, speed: npt.ArrayLike, errors: F64, cuts: list[int], ridge: float = 10.0) -> Texture:
        """``errors`` = band_log_power of (window - reconstruction) [N, 3, B] for features [N, D], speeds [N]."""
        x = np.concatenate([features, np.asarray(speed, np.float64)[:, None]], 1)
        mu, sd = x.mean(0), x.std(0) + 1e-6
        z, y = (x - mu) / sd, errors.reshape(len(errors), -1)
        bias = y.mean(0)
        weight = np.linalg.solve(z.T @ z + ridge * np.eye(z.shape[1]), z.T @ (y - bias))
        spread = ((z @ weight + bias - y) ** 2).mean(0)
        return cls(cuts, mu, sd, weight, bias, spread)

    def power(self, features: F64, speed: npt.ArrayLike) -> F64:
        """[N, 3, B] expected power per bin (exp of the log fit, bias-corrected)."""
        x = np.concatenate([features, np.asarray(speed, np.float64)[:, None]], 1)
        y = ((x - self.mu) / self.sd) @ self.weight + self.bias + 0.5 * self.spread
        return np.exp(y).reshape(len(x), 3, -1)

    def render(self, features: F64, speed: npt.ArrayLike, length: int, rng: np.random.Generator) -> F32:
        """[N, 3, length] noise with the predicted band powers, random phases."""
        p = self.power(features, speed)
        nbin = length // 2 + 1
        per_bin = np.zeros((len(p), 3, nbin))
        for b, (lo, hi) in enumerate(itertools.pairwise(self.cuts)):
            per_bin[..., lo:hi] = p[..., b : b + 1]
        amp = np.sqrt(per_bin * length / 2)
        coef = amp * (rng.standard_normal(amp.shape) + 1j * rng.standard_normal(amp.shape))
        return np.fft.irfft(coef, n=length, axis=-1).astype(np.float32)

    def state(self) -> dict[str, Any]:
        """Numbers only (checkpoint extra)."""
        return {
            "cuts": list(self.cuts),
            **{k: getattr(self, k).tolist() for k in ("mu", "sd", "weight", "bias", "spread")},
        }

    @classmethod
    def from_state(cls, s: dict[str, Any]) -> Texture:
        a = {k: np.asarray(s[k], np.float64) for k in ("mu", "sd", "weight", "bias", "spread")}
        return cls(list(s["cuts"]), **a)
