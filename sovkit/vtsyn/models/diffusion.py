"""DDPM in the VAE latent: the paper's linear schedule and forward process (Eq. 9), ancestral sampling
(reverse process Eq. 10, its mean Eq. 11, the step Eq. 12), the loss (Eq. 13), DDIM.

Indices are 0-based like diffusers: t = 0..T-1, beta[0] = beta_start, alpha_bar[t] = prod(1 - beta[:t+1]).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import torch
from torch import nn


def linear_beta_schedule(steps: int, beta_start: float = 1e-4, beta_end: float = 0.02) -> torch.Tensor:
    """[T] float64 betas, linear from beta_start to beta_end (the paper's schedule)."""
    return torch.linspace(beta_start, beta_end, steps, dtype=torch.float64)


def ddim_timesteps(train_steps: int, steps: int) -> list[int]:
    """Descending DDIM timesteps, "leading" spacing (diffusers' default): [T-T/s, ..., T/s, 0]."""
    if not 1 <= steps <= train_steps:
        raise ValueError(f"DDIM steps: need 1..{train_steps}, got {steps}")
    ratio = train_steps // steps
    return [i * ratio for i in reversed(range(steps))]


EpsFn = Callable[[torch.Tensor, torch.Tensor], torch.Tensor]  # (x_t [B, ...], t [B]) -> eps [B, ...]


class GaussianDiffusion(nn.Module):
    """Forward noising, the noise-prediction loss, and the two samplers; constants as float64 buffers."""

    betas: torch.Tensor
    alphas: torch.Tensor
    alphas_cumprod: torch.Tensor
    alphas_cumprod_prev: torch.Tensor
    posterior_variance: torch.Tensor

    def __init__(self, steps: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02, sigma: str = "beta"):
        super().__init__()
        betas = linear_beta_schedule(steps, beta_start, beta_end)  # [T]
        alphas = 1.0 - betas
        abar = torch.cumprod(alphas, dim=0)
        abar_prev = torch.cat([torch.ones(1, dtype=torch.float64), abar[:-1]])
        posterior_var = betas * (1.0 - abar_prev) / (1.0 - abar)
        self.steps, self.sigma = steps, sigma
        for name, value in {
            "betas": betas,
            "alphas": alphas,
            "alphas_cumprod": abar,
            "alphas_cumprod_prev": abar_prev,
            "posterior_variance": posterior_var,
        }.items():
            self.register_buffer(name, value, persistent=False)  # float64: 1 - abar near t = 0
        # the samplers' per-step scalars as Python floats: reading a CUDA buffer per step would sync the host
        self._scalars = {k: v.tolist() for k, v in (("betas", betas), ("alphas", alphas), ("abar", abar),
                                                     ("posterior_variance", posterior_var))}  # fmt: skip

    @staticmethod
    def _at(v: torch.Tensor, t: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        return v[t].reshape(-1, *([1] * (x.dim() - 1))).to(x.dtype)  # [B, 1, 1]

    def q_sample(self, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Eq. 9: x_t = sqrt(abar_t) x0 + sqrt(1 - abar_t) z."""
        abar = self._at(self.alphas_cumprod, t, x0)
        return abar.sqrt() * x0 + (1 - abar).sqrt() * noise

    def loss(self, eps_model: EpsFn, x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        """Eq. 13: || f_theta(c, x_t, t) - z ||^2 (the condition is bound into ``eps_model``)."""
        pred = eps_model(self.q_sample(x0, t, noise), t)
        return torch.mean((pred.float() - noise.float()) ** 2)

    def ddpm_step(self, x: torch.Tensor, eps: torch.Tensor, t: int, z: torch.Tensor) -> torch.Tensor:
        """Eq. 12: x_{t-1} = (x_t - beta_t / sqrt(1 - abar_t) eps) / sqrt(alpha_t) + sigma_t z (no noise at t = 0)."""
        c = self._scalars
        beta, alpha, abar = c["betas"][t], c["alphas"][t], c["abar"][t]
        mean: torch.Tensor = (x - beta / math.sqrt(1 - abar) * eps) / math.sqrt(alpha)
        if t == 0:
            return mean
        var = beta if self.sigma == "beta" else c["posterior_variance"][t]
        return mean + math.sqrt(var) * z

    def ddim_step(
        self,
        x: torch.Tensor,
        eps: torch.Tensor,
        t: int,
        t_prev: int,
        *,
        eta: float = 0.0,
        z: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """One DDIM update t -> t_prev (t_prev < 0: to the clean sample, abar = 1)."""
        abar = self._scalars["abar"][t]
        abar_prev = self._scalars["abar"][t_prev] if t_prev >= 0 else 1.0
        x0 = (x - math.sqrt(1 - abar) * eps) / math.sqrt(abar)
        sigma = eta * math.sqrt((1 - abar_prev) / (1 - abar) * (1 - abar / abar_prev))
        out: torch.Tensor = math.sqrt(abar_prev) * x0 + math.sqrt(max(0.0, 1 - abar_prev - sigma**2)) * eps
        if sigma > 0 and z is not None:
            out = out + sigma * z
        return out

    @torch.no_grad()
    def sample(
        self,
        eps_model: EpsFn,
        shape: tuple[int, ...],
        sampler: str = "ddim",
        steps: int = 50,
        *,
        eta: float = 0.0,
        generator: torch.Generator | None = None,
        device: torch.device | str = "cpu",
    ) -> torch.Tensor:
        """x_T ~ N(0, I) -> x_0, by ancestral DDPM (all T steps) or DDIM (``steps`` steps)."""
        x = torch.randn(shape, generator=generator, device=device)

        def noise() -> torch.Tensor:
            return torch.randn(shape, generator=generator, device=device)

        def tt(t: int) -> torch.Tensor:
            return torch.full((shape[0],), t, device=device, dtype=torch.long)

        if sampler == "ddpm":
            for t in reversed(range(self.steps)):
                x = self.ddpm_step(x, eps_model(x, tt(t)), t, noise())
            return x
        if sampler != "ddim":
            raise ValueError(f"sampler {sampler!r}: allowed ddpm, ddim")
        ts = ddim_timesteps(self.steps, steps)
        for i, t in enumerate(ts):
            t_prev = ts[i + 1] if i + 1 < len(ts) else -1
            x = self.ddim_step(x, eps_model(x, tt(t)), t, t_prev, eta=eta, z=noise() if eta > 0 else None)
        return x
