"""One data transform for every generator (issue 29, item 2): vtSyn and the baselines train on the same batches."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from sovkit.alignment.dataset import PairedDataset, condition_speed
from sovkit.vtsyn.baselines.config import load_models_config
from sovkit.vtsyn.baselines.train import encode_features, generator_tensors
from sovkit.vtsyn.eval.classifier import ArrayBatches
from sovkit.vtsyn.models.condition import ImageEncoder
from sovkit.vtsyn.training.cache import encode_all
from sovkit.vtsyn.training.config import load_config
from sovkit.vtsyn.training.data import PairBatches, make_loader
from sovkit.vtsyn.training.distributed import Context
from sovkit.vtsyn.training.rundir import Run
from sovkit.vtsyn.training.stages import Job
from sovkit.vtsyn.training.transform import TactileTransform, speed_gain
from tests.conftest import shared
from tests.eval_data import make_eval_dataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return shared(tmp_path_factory, "eval-dataset", make_eval_dataset) / "ds"


def vtsyn_job(ds: Path, tmp: Path) -> Job:
    cfg, text = load_config("tiny")
    ctx = Context(device=torch.device("cpu"), amp_dtype=None, seed=cfg.seed, quiet=True)
    return Job(cfg, text, ds, Run(tmp / "run"), ctx, quiet=True)


def first_batches(ds: torch.utils.data.Dataset, n: int, seed: int, k: int = 2) -> list[dict[str, torch.Tensor]]:
    out = []
    for i, b in enumerate(make_loader(ds, n, 16, seed=seed)):
        if i == k:
            break
        out.append(b)
    return out


@pytest.mark.parametrize("kind", ["cgan", "cvae", "diffwave"])
def test_every_generator_gets_vtsyns_normalised_batches(dataset: Path, tmp_path: Path, kind: str) -> None:
    job = vtsyn_job(dataset, tmp_path)
    transform, vt = job.vae_data()
    cfg, _ = load_models_config("tiny")
    assert replace(cfg.data, workers=0) == replace(job.cfg.data, workers=0)  # packaged: one data section
    theirs, tensors = generator_tensors(cfg, dataset)
    assert theirs.state() == transform.state()
    seed = job.cfg.seed
    mine = first_batches(vt, len(vt), seed)
    other = first_batches(ArrayBatches(tensors), len(tensors["tactile"]), cfg.seed)
    assert len(mine) == len(other) == 2
    for a, b in zip(mine, other, strict=True):
        torch.testing.assert_close(a["tactile"], b["tactile"], rtol=0, atol=0)
        torch.testing.assert_close(a["speed"], b["speed"], rtol=0, atol=0)
    # the units: speed-normalised road residual / scale, i.e. roughly [-1, 1]
    x = tensors["tactile"].numpy()
    assert transform.target == "residual" and transform.wheel_radius == cfg.data.wheel_radius_m
    assert 0.5 < float(np.percentile(np.abs(x), 99.5)) < 2.0
    del kind  # the three kinds read the same tensors (train_model -> generator_tensors)


def test_condition_features_are_the_same_for_vtsyn_and_the_baselines(dataset: Path) -> None:
    torch.manual_seed(0)
    encoder = ImageEncoder(32).eval()
    cfg, _ = load_models_config("tiny")
    d = cfg.data
    transform = TactileTransform.fit(d, PairedDataset(dataset, d.train_split))
    ds = PairBatches(dataset, d.train_split, transform=transform, crop_top=d.crop_top, image_size=d.image_size)
    theirs = encode_features(encoder, ds, torch.device("cpu"))
    from sovkit.vtsyn.models.vae import TactileVAE

    _, mine, _ = encode_all(TactileVAE(load_config("tiny")[0].vae).eval(), encoder, ds, 0, torch.device("cpu"))
    torch.testing.assert_close(mine, theirs)


def test_the_transform_round_trips_and_uses_the_condition_speed(dataset: Path) -> None:
    cfg, _ = load_models_config("tiny")
    base = PairedDataset(dataset, "train")
    t = TactileTransform.fit(cfg.data, base)
    rows = [base.rows[j] for j in base.indices[:8]]
    v = np.asarray([condition_speed(r) for r in rows], np.float32)
    w = np.asarray(base.tactile[np.asarray(base.indices[:8])], np.float32)
    assert np.allclose(t.gain(v)[:, 0, 0], speed_gain(v, 0.30) * t.scale[0])
    signal = TactileTransform.fit(cfg.data.__class__(target="signal", speed_norm=False), base)
    x = signal.to_model(w, v)
    np.testing.assert_allclose(signal.from_model(x, v, np.random.default_rng(0)), w, rtol=1e-5, atol=1e-4)
    assert TactileTransform.from_state(t.state()).state() == t.state()


@pytest.mark.parametrize("name", ["tiny", "small", "paper", "paper-exact"])
def test_packaged_vtsyn_and_baseline_configs_share_the_data_transform(name: str) -> None:
    vt, _ = load_config(name)
    models, _ = load_models_config(name)
    assert replace(vt.data, workers=0) == replace(models.data, workers=0)
    assert (vt.condition.dim, vt.condition.speed) == (models.condition.dim, models.condition.speed)


def test_paper_exact_switches_every_deviation_to_the_papers_choice() -> None:
    from sovkit.tools.cmd_align import load_params

    cfg, _ = load_config("paper-exact")
    paper, _ = load_config("paper")
    assert not cfg.data.speed_norm and cfg.data.target == "signal" and not cfg.condition.speed
    assert (cfg.sample.sampler, cfg.diffusion.sigma, cfg.diffusion.steps) == ("ddpm", "beta", 1000)
    assert (cfg.vae, cfg.unet) == (paper.vae, paper.unet)  # the sizes stay the paper config's
    window, _ = load_params("paper-exact", {})
    assert (window.reference, window.odometry, window.keyframe_every_m) == ("wheel", "rtk", 0.0)
    assert (window.d_near, window.d_far) == (0.6, 20.0)
