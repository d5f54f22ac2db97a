"""Baseline networks at tiny size: shapes, the CGAN's two losses, DiffWave's non-causal receptive field, configs."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from sovkit.errors import ConfigError
from sovkit.vtsyn.baselines.config import load_models_config
from sovkit.vtsyn.baselines.train import build_generator
from sovkit.vtsyn.training.distributed import Noise

torch.set_num_threads(1)


def batch(n: int = 4, length: int = 64) -> dict[str, torch.Tensor]:
    g = torch.Generator().manual_seed(0)
    return {"tactile": torch.rand(n, 3, length, generator=g) * 2 - 1, "feature": torch.randn(n, 256, generator=g),
            "speed": torch.full((n,), 8.0)}  # fmt: skip


def noise() -> Noise:
    return Noise(torch.Generator().manual_seed(1), 0, 1, torch.device("cpu"))


@pytest.mark.parametrize("kind", ["cgan", "cvae", "diffwave"])
def test_each_baseline_has_a_finite_loss_and_makes_windows(kind: str) -> None:
    from sovkit.vtsyn.baselines import cgan, cvae, diffwave

    cfg, _ = load_models_config("tiny")
    model, objective, save = build_generator(kind, cfg, 64)
    loss = objective(batch(), noise())
    assert loss.ndim == 0 and torch.isfinite(loss)
    loss.backward()
    unused = {"cond.null"}  # the guidance null vector of ConditionEmbedding: baselines train without dropout
    assert all(p.grad is not None for n, p in save["model"].named_parameters() if n not in unused)
    b, gen = batch(), torch.Generator().manual_seed(2)
    model.eval()
    if kind == "cgan":
        out = cgan.generate(model, b["feature"], b["speed"], gen)  # type: ignore[arg-type]
    elif kind == "cvae":
        out = cvae.generate(model, b["feature"], b["speed"], gen)  # type: ignore[arg-type]
    else:
        sched = diffwave.schedule(cfg.diffwave)
        out = diffwave.generate(model, sched, b["feature"], b["speed"], length=64, generator=gen)  # type: ignore[arg-type]
    assert out.shape == (4, 3, 64) and torch.isfinite(out).all()


def test_cgan_generator_term_does_not_train_the_discriminator() -> None:
    from torch.func import functional_call

    cfg, _ = load_models_config("tiny")
    _, objective, save = build_generator("cgan", cfg, 64)
    b = batch()
    fake = objective.gen(torch.randn(4, cfg.cgan.noise_dim), b["feature"], b["speed"])  # type: ignore[operator]
    fixed = {k: p.detach() for k, p in save["discriminator"].named_parameters()}
    (-functional_call(save["discriminator"], fixed, (fake, b["feature"], b["speed"])).mean()).backward()
    assert all(p.grad is None for p in save["discriminator"].parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in save["model"].parameters())


def test_diffwave_sees_both_sides() -> None:
    cfg, _ = load_models_config("tiny")
    net, _, _ = build_generator("diffwave", cfg, 64)
    torch.nn.init.normal_(net.output.weight)  # zero-initialised output: give it a signal
    x = torch.zeros(1, 3, 64, requires_grad=True)
    out = net(x, torch.tensor([10]), torch.zeros(1, 256), torch.tensor([8.0]))
    out[0, :, 32].sum().backward()
    assert x.grad is not None
    assert x.grad[0, :, 40:].abs().sum() > 0 and x.grad[0, :, :24].abs().sum() > 0  # non-causal


def test_models_config_errors_name_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("cgan: {noise_dim: many}\n")
    with pytest.raises(ConfigError, match=r"cgan\.noise_dim"):
        load_models_config(str(bad))
    with pytest.raises(ConfigError, match="packaged configs: tiny, small, paper, paper-exact"):
        load_models_config("nope")
