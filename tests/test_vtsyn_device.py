"""Every tensor on its module's device, checked on the CPU: the samplers, the baseline generators,
the objectives, the road classifier, RNG states after a ``map_location`` move, SyncBatchNorm on CUDA.

Inside ``with torch.device("meta")`` a tensor made without an explicit device lands on the meta
device (no data), and using it with the models' CPU tensors raises; so a call that runs to the
end there made everything on the device it was given. On a GPU the same calls would mix CPU and
CUDA tensors instead (tests/test_vtsyn_cuda.py runs them there).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image
from torch import nn

from sovkit.vtsyn.baselines.config import load_models_config
from sovkit.vtsyn.baselines.generate import BaselineSynth
from sovkit.vtsyn.baselines.train import build_generator
from sovkit.vtsyn.eval.classifier import ClassifierObjective, RoadCNN, apply
from sovkit.vtsyn.live.model import LiveModel
from sovkit.vtsyn.models.condition import ImageEncoder, LabelHead
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.models.layers import SyncBatchNorm1d, sync_batchnorms
from sovkit.vtsyn.models.vae import TactileVAE
from sovkit.vtsyn.sampling.synthesizer import Synthesizer
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.config import load_config
from sovkit.vtsyn.training.distributed import Noise
from sovkit.vtsyn.training.objectives import Denoiser, DiffusionObjective, LabelObjective, VaeObjective
from sovkit.vtsyn.training.transform import TactileTransform

torch.set_num_threads(1)
CPU = torch.device("cpu")
LENGTH = 64


def untrained_synth() -> Synthesizer:
    """A tiny-config Synthesizer with random weights on the CPU (window length 64)."""
    cfg = load_config("tiny")[0]
    dc, cz = cfg.diffusion, cfg.vae.latent_channels
    torch.manual_seed(0)
    transform = TactileTransform.from_state({"scale": [1.0, 1.0, 1.0], "wheel_radius": 0.30})
    return Synthesizer(cfg, TactileVAE(cfg.vae).eval(), ImageEncoder(cfg.condition.dim).eval(), Denoiser(cfg).eval(),
                       GaussianDiffusion(dc.steps, dc.beta_start, dc.beta_end, dc.sigma), transform,
                       torch.zeros(cz), torch.ones(cz), LENGTH, CPU)  # fmt: skip


def jpeg(path: Path | None = None) -> bytes:
    buf = io.BytesIO()
    Image.fromarray((np.arange(54 * 96 * 3) % 251).astype(np.uint8).reshape(54, 96, 3)).save(buf, "JPEG")
    if path is not None:
        path.write_bytes(buf.getvalue())
    return buf.getvalue()


def noise(world: int = 1) -> Noise:
    return Noise(torch.Generator("cpu").manual_seed(1), 0, world, CPU)


def test_vtsyn_sampling_and_objectives_make_nothing_off_their_device(tmp_path: Path) -> None:
    synth = untrained_synth()
    live = LiveModel(synth, "untrained", sampler="ddim", steps=2)
    cfg = synth.cfg
    image = tmp_path / "frame.jpg"
    frame = jpeg(image)
    diffusion = GaussianDiffusion(20)
    vae, head = TactileVAE(cfg.vae), LabelHead(ImageEncoder(cfg.condition.dim), 3)
    objectives = {
        "vae": (VaeObjective(vae), {"tactile": torch.rand(4, 3, LENGTH) * 2 - 1}),
        "condition": (LabelObjective(head), {"image": torch.randn(2, 3, 48, 64), "label": torch.tensor([0, 2])}),
        "diffusion": (DiffusionObjective(Denoiser(cfg), diffusion, 0.5),
                      {"latent": torch.randn(4, 4, LENGTH // vae.factor), "feature": torch.randn(4, cfg.condition.dim),
                       "speed": torch.full((4,), 8.0)}),
    }  # fmt: skip
    with torch.device("meta"):
        for sampler, steps in (("ddpm", 20), ("ddim", 4)):
            gen = torch.Generator("cpu").manual_seed(0)
            x = diffusion.sample(lambda x, t: 0.1 * x, (2, 4, 8), sampler, steps, eta=1.0, generator=gen, device=CPU)
            assert x.device == CPU and torch.isfinite(x).all()
        features = synth.features([image, image])
        speed = torch.tensor([5.0, 9.0], device=CPU)
        for guidance in (1.0, 1.5):  # the condition embedded once, and classifier-free guidance
            windows = synth.generate(features, speed, steps=2, guidance=guidance)
            assert windows.shape == (2, 3, LENGTH) and np.isfinite(windows).all()
        assert live.predict(frame, 8.0).shape == (3, LENGTH)
        d = noise(world=2)
        assert {d.randn(2, 3).device, d.randint(10, 2).device, d.rand(2).device} == {CPU}
        for name, (objective, batch) in objectives.items():
            loss = objective(batch, noise())
            loss.backward()
            assert loss.device == CPU and torch.isfinite(loss), name


def test_baseline_generators_make_nothing_off_their_device(tmp_path: Path) -> None:
    cfg, _ = load_models_config("tiny")
    image = tmp_path / "frame.jpg"
    jpeg(image)
    encoder = ImageEncoder(cfg.condition.dim).eval()
    transform = TactileTransform.from_state({"scale": [1.0, 1.0, 1.0], "wheel_radius": 0.30})
    torch.manual_seed(0)
    synths = {kind: BaselineSynth(kind, cfg, encoder, build_generator(kind, cfg, LENGTH)[0].eval(), transform, LENGTH,
                                  CPU) for kind in ("cgan", "cvae", "diffwave")}  # fmt: skip
    objectives = {kind: build_generator(kind, cfg, LENGTH)[1] for kind in synths}
    batch = {"tactile": torch.rand(4, 3, LENGTH) * 2 - 1, "feature": torch.randn(4, cfg.condition.dim),
             "speed": torch.full((4,), 8.0), "label": torch.tensor([0, 1, 2, 0])}  # fmt: skip
    objectives["classifier"] = ClassifierObjective(RoadCNN(cfg.classifier, 3))
    with torch.device("meta"):
        features = synths["cgan"].features([image, image, image])
        for kind, synth in synths.items():
            out = synth.generate(features, torch.tensor([4.0, 7.0, 10.0], device=CPU), seed=3)
            assert out.shape == (3, 3, LENGTH) and np.isfinite(out).all(), kind
        for kind, objective in objectives.items():
            loss = objective(batch, noise())
            loss.backward()
            assert loss.device == CPU and torch.isfinite(loss), kind


class Seen(Exception):
    """Raised by the forward hook once it has seen the input's device."""


def test_the_classifier_runs_on_its_models_device() -> None:
    cfg, _ = load_models_config("tiny")
    torch.manual_seed(0)
    model = RoadCNN(cfg.classifier, 3)
    windows = np.random.default_rng(0).standard_normal((5, 3, LENGTH)).astype(np.float32)
    pred, feats = apply(model, windows)
    with torch.device("meta"):
        again = apply(model, windows)
    assert np.array_equal(again[0], pred) and np.allclose(again[1], feats)
    assert feats.shape == (5, cfg.classifier.features)
    seen: list[torch.device] = []

    def hook(_module: nn.Module, args: tuple[torch.Tensor, ...]) -> None:
        seen.append(args[0].device)
        raise Seen

    model.to("meta").encoder.register_forward_pre_hook(hook)  # a model trained on another device
    with pytest.raises(Seen):
        apply(model, windows)
    assert seen == [torch.device("meta")]


def test_rng_states_resume_after_a_map_location_move(tmp_path: Path) -> None:
    torch.manual_seed(3)
    gen = torch.Generator("cpu").manual_seed(5)
    lin = nn.Linear(3, 2)
    path = ckpt.checkpoint_path(tmp_path, "toy")
    ckpt.save(path, {"model": {"lin": lin.state_dict()}, "optimizer": {"state": {}}, "rng": ckpt.rng_state(gen)})
    want = torch.rand(4), torch.rand(4, generator=gen)
    state = ckpt.load(path, "meta")  # what --resume on a GPU does: map_location="cuda:0"
    assert state["model"]["lin"]["weight"].device.type == "meta"  # the weights moved ...
    torch.manual_seed(99)
    other = torch.Generator("cpu").manual_seed(0)
    ckpt.set_rng_state(state["rng"], other)  # ... and the RNG states still restore
    assert torch.equal(torch.rand(4), want[0]) and torch.equal(torch.rand(4, generator=other), want[1])


def test_torch_syncbatchnorm_under_ddp_on_cuda_only() -> None:
    cfg = load_config("tiny")[0]
    torch.manual_seed(0)
    encoder, vae = ImageEncoder(cfg.condition.dim), TactileVAE(cfg.vae)
    before = {k: v.clone() for k, v in encoder.state_dict().items()}
    norms = [type(m) for m in encoder.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    assert norms and set(norms) == {nn.BatchNorm2d}
    for device, world in ((CPU, 2), (torch.device("cuda", 0), 1)):  # gloo, or one process: left as they are
        assert sync_batchnorms(encoder, device, world) is encoder
        assert {type(m) for m in vae.modules() if isinstance(m, nn.BatchNorm1d)} == {SyncBatchNorm1d}
        assert sum(isinstance(m, nn.BatchNorm2d) for m in encoder.modules()) == len(norms)
    objective = LabelObjective(LabelHead(encoder, 3))
    assert sync_batchnorms(objective, torch.device("cuda", 0), 2) is objective  # converted in place
    kinds = {type(m) for m in encoder.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)}
    assert kinds == {nn.SyncBatchNorm} and sum(isinstance(m, nn.SyncBatchNorm) for m in encoder.modules()) == len(norms)
    after = encoder.state_dict()  # same names and values: checkpoints load either way
    assert after.keys() == before.keys() and all(torch.equal(after[k], before[k]) for k in before)
