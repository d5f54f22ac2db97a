"""The trainer's CUDA paths on a GPU (``@pytest.mark.cuda``: skipped only where torch sees no CUDA device).

benchmarks/gpu_check.sh runs these, then the commands end to end (train, --resume, sample,
evaluate, predict) on the GPU. tests/test_vtsyn_device.py checks the same call sites on the CPU.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from torch import nn

from sovkit.vtsyn.baselines.config import load_models_config
from sovkit.vtsyn.baselines.generate import BaselineSynth
from sovkit.vtsyn.baselines.train import build_generator
from sovkit.vtsyn.eval.classifier import RoadCNN, apply
from sovkit.vtsyn.live.model import LiveModel
from sovkit.vtsyn.models.condition import ImageEncoder
from sovkit.vtsyn.models.layers import sync_batchnorms
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.config import OptimConfig
from sovkit.vtsyn.training.distributed import Context
from sovkit.vtsyn.training.loop import fit
from sovkit.vtsyn.training.rundir import Run
from sovkit.vtsyn.training.transform import TactileTransform
from tests.test_vtsyn_device import LENGTH, jpeg, untrained_synth

pytestmark = pytest.mark.cuda
CUDA = torch.device("cuda", 0)


def test_samplers_and_generators_on_cuda(tmp_path: Path) -> None:
    synth = untrained_synth()
    for m in (synth.vae, synth.encoder, synth.denoiser, synth.diffusion):
        m.to(CUDA)
    synth.latent_mean, synth.latent_std, synth.device = synth.latent_mean.to(CUDA), synth.latent_std.to(CUDA), CUDA
    image = tmp_path / "frame.jpg"
    frame = jpeg(image)
    features = synth.features([image, image])
    assert features.device == CUDA
    for guidance in (1.0, 1.5):
        w = synth.generate(features, torch.tensor([5.0, 9.0]), steps=3, guidance=guidance)
        assert w.shape == (2, 3, LENGTH) and np.isfinite(w).all()
    assert np.isfinite(LiveModel(synth, "untrained", steps=3).predict(frame, 8.0)).all()
    cfg, _ = load_models_config("tiny")
    transform = TactileTransform.from_state({"scale": [1.0, 1.0, 1.0], "wheel_radius": 0.30})
    encoder = ImageEncoder(cfg.condition.dim).to(CUDA).eval()
    for kind in ("cgan", "cvae", "diffwave"):  # a CUDA generator: torch.randn on the CPU raised with it
        model = build_generator(kind, cfg, LENGTH)[0].to(CUDA).eval()
        b = BaselineSynth(kind, cfg, encoder, model, transform, LENGTH, CUDA)
        out = b.generate(b.features([image, image]), torch.tensor([4.0, 7.0]), seed=1)
        assert out.shape == (2, 3, LENGTH) and np.isfinite(out).all(), kind


def test_classifier_on_cuda_agrees_with_the_cpu() -> None:
    cfg, _ = load_models_config("tiny")
    torch.manual_seed(0)
    model = RoadCNN(cfg.classifier, 3).eval()
    windows = np.random.default_rng(0).standard_normal((9, 3, LENGTH)).astype(np.float32)
    pred, feats = apply(model, windows)
    pred_gpu, feats_gpu = apply(model.to(CUDA), windows)  # sov evaluate: trained on the GPU, applied there
    assert np.array_equal(pred, pred_gpu) and np.allclose(feats, feats_gpu, atol=1e-4)


class Noisy(nn.Module):
    """An objective that uses the run's noise (so resuming must restore the RNG states)."""

    def __init__(self) -> None:
        super().__init__()
        self.w = nn.Parameter(torch.ones(3))

    def forward(self, batch: dict[str, torch.Tensor], noise: Any) -> torch.Tensor:
        return ((self.w - batch["x"].mean() - noise.randn(1, 3)[0]) ** 2).sum()


def _fit(tmp: Path, model: Noisy, **kw: Any) -> Any:
    batches = lambda epoch, skip: [{"x": torch.full((2,), float(i))} for i in range(skip, 4)]  # noqa: E731
    tmp.mkdir(exist_ok=True)
    return fit("toy", model.to(CUDA), Context(CUDA, None, seed=0, quiet=True), OptimConfig(epochs=2, batch_size=2,
               lr=0.1), batches=batches, steps_per_epoch=4, run=Run(tmp), save={"toy": model}, extra={},
               config_text="name: toy\n", quiet=True, **kw)  # fmt: skip


def test_resume_on_cuda_is_exact(tmp_path: Path) -> None:
    whole, parts = Noisy(), Noisy()
    _fit(tmp_path / "whole", whole)
    assert not _fit(tmp_path / "parts", parts, stop_after=3).finished
    state = ckpt.load(ckpt.checkpoint_path(tmp_path / "parts", "toy"), CUDA)
    assert state["model"]["toy"]["w"].device == CUDA and state["rng"]["torch"].device.type == "cpu"
    resumed = Noisy()
    assert _fit(tmp_path / "parts", resumed, resume=True).finished
    assert torch.allclose(resumed.w, whole.w)


def test_torch_syncbatchnorm_runs_on_cuda() -> None:
    torch.manual_seed(0)
    plain = ImageEncoder(32).to(CUDA).train()
    synced = sync_batchnorms(ImageEncoder(32).to(CUDA).train(), CUDA, 2)
    synced.load_state_dict(plain.state_dict())
    x = torch.randn(4, 3, 48, 64, device=CUDA)
    assert torch.allclose(plain(x), synced(x), atol=1e-4)  # one process: the global batch is the local one
