"""vtSyn unit tests: block shapes, attention residuals, schedule and steps against diffusers,
checkpoints, the NaN stop, config errors. Fast (tiny tensors, one thread)."""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch  # the dev extra brings torch and diffusers: these tests never skip

from sovkit.errors import ConfigError
from sovkit.vtsyn.errors import CheckpointError, TrainingError
from sovkit.vtsyn.eval.spectra import freq_similarity, per_road_spectral_match
from sovkit.vtsyn.models.condition import ConditionEmbedding, ImageEncoder
from sovkit.vtsyn.models.diffusion import GaussianDiffusion, ddim_timesteps, linear_beta_schedule
from sovkit.vtsyn.models.layers import SyncBatchNorm1d
from sovkit.vtsyn.models.unet1d import UNet1D
from sovkit.vtsyn.models.vae import ConvLayer, SelfAttention1D, TactileVAE
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.config import load_config
from sovkit.vtsyn.training.distributed import Context
from sovkit.vtsyn.training.loop import fit
from sovkit.vtsyn.training.objectives import Denoiser
from sovkit.vtsyn.training.rundir import Run
from tests.conftest import sov_cmd

torch.set_num_threads(1)


@pytest.mark.parametrize(("name", "length", "latent"), [("tiny", 256, (4, 32)), ("paper", 1024, (8, 64))])
def test_vae_shapes_through_every_block(name: str, length: int, latent: tuple[int, int]) -> None:
    cfg = load_config(name)[0].vae
    vae = TactileVAE(cfg).eval()
    x = torch.rand(2, 3, length) * 2 - 1
    h = x
    for i, layer in enumerate(vae.encoder.layers):
        h = layer(h)
        assert h.shape == (2, cfg.channels[i], length // int(np.prod(cfg.strides[: i + 1])))
        if i == 1:
            assert vae.encoder.attention(h).shape == h.shape
    mean, logvar = vae.encoder(x)
    assert mean.shape == logvar.shape == (2, *latent)
    recon = vae.decoder(mean)
    assert recon.shape == x.shape and recon.abs().max() <= 1  # tanh output
    assert vae.loss(x, torch.randn_like(mean)).ndim == 0


def test_conv_layer_residual_and_transpose_lengths() -> None:
    assert ConvLayer(3, 8, 2)(torch.zeros(1, 3, 64)).shape == (1, 8, 32)
    assert ConvLayer(8, 8, 1)(torch.zeros(1, 8, 64)).shape == (1, 8, 64)
    assert ConvLayer(8, 4, 2, transpose=True)(torch.zeros(1, 8, 32)).shape == (1, 4, 64)
    same = ConvLayer(8, 8, 1).eval()
    assert isinstance(same.skip, torch.nn.Identity)


def test_attention_block_residual_paths() -> None:
    att = SelfAttention1D(16, 4).eval()
    x = torch.randn(2, 16, 10)
    with torch.no_grad():
        att.ffn[-1].weight.zero_()
        att.ffn[-1].bias.zero_()
        xt = x.transpose(1, 2)
        ln = att.norm(xt)
        expected = (att.mha(ln, ln, ln, need_weights=False)[0] + xt).transpose(1, 2)  # Eq. 6, FFN adds 0
        assert torch.allclose(att(x), expected, atol=1e-6)
        att.mha.out_proj.weight.zero_()
        att.mha.out_proj.bias.zero_()
        assert torch.equal(att(x), x)  # both branches zero: the residuals pass x through unchanged


def test_unet_condition_and_image_encoder_shapes() -> None:
    cfg = load_config("tiny")[0]
    unet = UNet1D(cfg.unet, 4, 256)
    out = unet(torch.randn(3, 4, 32), torch.tensor([0, 500, 999]), torch.randn(3, 256))
    assert out.shape == (3, 4, 32)
    assert torch.count_nonzero(out) == 0  # zero-initialised output conv: starts by predicting 0
    enc = ImageEncoder(256).eval()
    assert enc(torch.randn(2, 3, 48, 64)).shape == (2, 256)
    emb = ConditionEmbedding(256, speed=True)
    keep = torch.tensor([True, False])
    c = emb(torch.randn(2, 256), torch.tensor([5.0, 9.0]), keep)
    assert c.shape == (2, 256) and torch.equal(c[1], emb.null.detach())
    d = Denoiser(cfg)
    assert d.guided(torch.randn(2, 4, 32), torch.tensor([1, 2]), torch.randn(2, 256), torch.ones(2), 2.0).shape == (
        2,
        4,
        32,
    )


def test_sync_batchnorm_is_batchnorm_in_one_process() -> None:
    torch.manual_seed(0)
    a, b = SyncBatchNorm1d(5), torch.nn.BatchNorm1d(5)
    x = torch.randn(4, 5, 7)
    assert torch.allclose(a(x), b(x)) and torch.allclose(a.running_var, b.running_var)


def test_schedule_matches_diffusers() -> None:
    import diffusers

    ours = GaussianDiffusion(1000, 1e-4, 0.02)
    ref = diffusers.DDPMScheduler(num_train_timesteps=1000, beta_start=1e-4, beta_end=0.02, beta_schedule="linear")
    assert torch.allclose(ours.betas.float(), ref.betas, atol=1e-8)
    assert torch.allclose(ours.alphas.float(), ref.alphas, atol=1e-7)
    assert torch.allclose(ours.alphas_cumprod.float(), ref.alphas_cumprod, rtol=1e-5, atol=1e-6)
    post = torch.tensor([float(ref._get_variance(t)) for t in range(1, 1000)], dtype=torch.float64)
    assert torch.allclose(ours.posterior_variance[1:], post, rtol=1e-3)  # diffusers: float32 near t = 0
    assert linear_beta_schedule(1000)[0] == 1e-4 and linear_beta_schedule(1000)[-1] == pytest.approx(0.02)


@pytest.mark.parametrize("t", [999, 500, 10, 1])
def test_ddpm_step_matches_diffusers_fixed_large(t: int) -> None:
    import diffusers

    ours = GaussianDiffusion(1000, 1e-4, 0.02, sigma="beta")  # paper Eq. 12: sigma_t^2 = 1 - alpha_t
    ref = diffusers.DDPMScheduler(
        num_train_timesteps=1000, beta_start=1e-4, beta_end=0.02, clip_sample=False, variance_type="fixed_large"
    )
    x, eps = torch.randn(2, 4, 16, generator=torch.Generator().manual_seed(1)), torch.randn(2, 4, 16)
    expected = ref.step(eps, t, x, generator=torch.Generator().manual_seed(3)).prev_sample
    z = torch.randn(x.shape, generator=torch.Generator().manual_seed(3))
    # diffusers keeps its schedule in float32: at small t 1 - abar_t loses ~1e-4 relative precision
    assert torch.allclose(ours.ddpm_step(x, eps, t, z), expected, atol=2e-3 if t < 10 else 2e-4)


def test_ddim_steps_match_diffusers() -> None:
    import diffusers

    ours = GaussianDiffusion(1000, 1e-4, 0.02)
    ref = diffusers.DDIMScheduler(
        num_train_timesteps=1000, beta_start=1e-4, beta_end=0.02, clip_sample=False, set_alpha_to_one=True
    )
    ref.set_timesteps(50)
    ts = ddim_timesteps(1000, 50)
    assert ts == ref.timesteps.tolist()
    x, eps = torch.randn(2, 4, 16), torch.randn(2, 4, 16)
    for i in (0, 20, 49):
        t_prev = ts[i + 1] if i + 1 < len(ts) else -1
        expected = ref.step(eps, ts[i], x, eta=0.0).prev_sample
        assert torch.allclose(ours.ddim_step(x, eps, ts[i], t_prev), expected, atol=1e-5)


def test_samplers_run_and_reject_unknown() -> None:
    d = GaussianDiffusion(50)
    zero = lambda x, t: torch.zeros_like(x)  # noqa: E731
    assert d.sample(zero, (2, 3, 8), "ddim", 5).shape == (2, 3, 8)
    assert d.sample(zero, (2, 3, 8), "ddpm").shape == (2, 3, 8)
    with pytest.raises(ValueError, match="sampler"):
        d.sample(zero, (1, 1, 1), "euler")


class Toy(torch.nn.Module):
    """An objective with one parameter; its loss turns NaN at ``nan_at``."""

    def __init__(self, nan_at: int | None = None) -> None:
        super().__init__()
        self.w = torch.nn.Parameter(torch.ones(3))
        self.calls, self.nan_at = 0, nan_at

    def forward(self, batch: dict[str, Any], noise: Any) -> Any:
        self.calls += 1
        loss = ((self.w - batch["x"].mean()) ** 2).sum() + 0 * noise.randn(1, 1).sum()
        return loss * float("nan") if self.calls == self.nan_at else loss


def _fit(tmp: Path, model: Toy, **kw: Any) -> Any:
    from sovkit.vtsyn.training.config import OptimConfig

    batches = lambda epoch, skip: [{"x": torch.full((2,), float(i))} for i in range(skip, 4)]  # noqa: E731
    ctx = Context(torch.device("cpu"), None, seed=0, quiet=True)
    return fit(
        "toy",
        model,
        ctx,
        OptimConfig(epochs=2, batch_size=2, lr=0.1),
        batches=batches,
        steps_per_epoch=4,
        run=Run(tmp),
        save={"toy": model},
        extra={"scale": [1.0, 2.0, 3.0]},
        config_text="name: toy\n",
        quiet=True,
        **kw,
    )


def test_nan_loss_stops_with_stage_and_step(tmp_path: Path) -> None:
    with pytest.raises(TrainingError, match=r"toy: loss is nan at step 3"):
        _fit(tmp_path, Toy(nan_at=3))


def test_checkpoint_round_trip_loads_weights_only(tmp_path: Path) -> None:
    model = Toy()
    result = _fit(tmp_path, model)
    assert result.finished and result.steps == 8
    state = ckpt.load(ckpt.checkpoint_path(tmp_path, "toy"))
    assert state["done"] and state["step"] == 8 and state["extra"]["scale"] == [1.0, 2.0, 3.0]
    assert torch.equal(state["model"]["toy"]["w"], model.w.detach())
    assert state["config"] == "name: toy\n" and "noise" in state["rng"]
    fresh = Toy()
    fresh.load_state_dict(state["model"]["toy"])
    assert torch.equal(fresh.w, model.w)
    assert [r["step"] for r in Run(tmp_path).losses("toy")] == list(range(1, 9))
    assert (tmp_path / "loss_toy.png").stat().st_size > 0


class NotATensor:
    pass


def test_checkpoint_with_pickled_objects_is_refused(tmp_path: Path) -> None:
    torch.save({"model": NotATensor()}, tmp_path / "bad.pt")
    with pytest.raises(CheckpointError, match="cannot load"):
        ckpt.load(tmp_path / "bad.pt")


def test_config_errors_name_the_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("vae: {kl_weight: lots}\n")
    with pytest.raises(ConfigError, match=r"vae\.kl_weight: expected a number, got 'lots'"):
        load_config(str(bad))
    bad.write_text("diffusion: {sampler: euler}\n")
    with pytest.raises(ConfigError, match=r"diffusion\.sampler: unknown key; allowed: steps"):
        load_config(str(bad))
    bad.write_text("condition: {mode: thawed}\n")
    with pytest.raises(ConfigError, match=r"condition\.mode: expected one of 'frozen', 'finetune'"):
        load_config(str(bad))
    bad.write_text("vae: {strides: [2, 2, 3, 1]}\n")
    with pytest.raises(ConfigError, match=r"vae: strides: each must be 1 or 2"):
        load_config(str(bad))
    with pytest.raises(ConfigError, match="no such config file"):
        load_config(str(tmp_path / "missing.yaml"))


def test_cli_config_error_is_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_text("unet: {channels: [30]}\n")
    (tmp_path / "ds").mkdir()
    (tmp_path / "ds" / "manifest.json").write_text("{}")
    proc = subprocess.run(
        sov_cmd("train", "vae", str(tmp_path / "ds"), "--config", str(bad), "--out", str(tmp_path / "r")),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines() == [
        f"sov train: error: {bad}: unet: channels: need one or more multiples of 8 (GroupNorm groups)"
    ]


def test_spectral_metrics() -> None:
    rng = np.random.default_rng(0)
    x = np.sin(np.linspace(0, 40, 128))[None, None, :] * np.ones((4, 3, 1)) + 0.01 * rng.standard_normal((4, 3, 128))
    assert freq_similarity(x, x) == pytest.approx(1.0)
    assert freq_similarity(x, x + 500.0) == pytest.approx(1.0)  # the mean (centripetal) is removed
    noise = rng.standard_normal((4, 3, 128))
    assert freq_similarity(x, noise) < 0.5
    match = per_road_spectral_match(x, x, ["a", "a", "b", "b"])
    assert match == pytest.approx({"a": 1.0, "b": 1.0})


def test_the_condition_embedded_once_equals_the_per_step_condition() -> None:
    """Sampling embeds (feature, speed) once per window (online prediction, `sov sample`): same eps."""
    cfg = load_config("tiny")[0]
    den = Denoiser(cfg).eval()
    x = torch.randn(2, cfg.vae.latent_channels, 32)
    t, f, v = torch.tensor([5, 900]), torch.randn(2, cfg.condition.dim), torch.tensor([3.0, 10.0])
    with torch.no_grad():
        assert torch.allclose(den.cached(x, t, den.condition(f, v)), den(x, t, f, v), atol=1e-6)
