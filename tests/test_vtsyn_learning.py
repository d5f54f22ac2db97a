"""vtSyn end to end on simulated drives: `sov train all` with the tiny config learns, resumes exactly,
and `sov sample` writes the samples contract.

Learning is shown against controls, never tuned constants: the VAE's reconstruction error
against the data's own spread, the diffusion loss against its own start, and conditional
samples against the same model given shuffled conditions, on a held-out drive.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest
import torch  # the dev extra brings torch: these tests never skip

from sovkit.alignment.dataset import PairedDataset
from sovkit.vtsyn.eval.spectra import per_road_spectral_match
from sovkit.vtsyn.sampling.synthesizer import Synthesizer
from sovkit.vtsyn.training.api import train
from sovkit.vtsyn.training.transform import speeds_of
from tests.conftest import sov_cmd
from tests.vtsyn_data import make_datasets

torch.set_num_threads(1)
# dataset + tiny training run once per session: generous timeouts for a loaded CI machine
pytestmark = pytest.mark.timeout(900)


@pytest.fixture(scope="session")
def drives(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    root = tmp_path_factory.getbasetemp() / "vtsyn-data"
    train_ds, heldout = make_datasets(root, (5, 6))
    return {"train": train_ds, "heldout": heldout}


@pytest.fixture(scope="session")
def tiny_run(drives: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    run = tmp_path_factory.getbasetemp() / "vtsyn-tiny-run"
    if not (run / "checkpoints" / "diffusion.pt").exists():
        proc = subprocess.run(
            sov_cmd("train", "all", str(drives["train"]), "--config", "tiny", "--out", str(run), "-q"),
            capture_output=True,
            text=True,
            timeout=600,
        )
        assert proc.returncode == 0, proc.stderr
    return run


def test_tiny_run_directory_is_complete(tiny_run: Path, drives: dict[str, Path]) -> None:
    info = json.loads((tiny_run / "run.json").read_text())
    assert set(info["stages"]) == {"vae", "condition", "diffusion"}
    assert all(s["finished"] for s in info["stages"].values())
    assert set(info["tactile_scale"]) == {"radial", "tangential", "lateral"}
    assert info["condition_weights"].startswith("random init + pretrained on 3 road_type x lighting labels")
    assert info["dataset_manifest_sha256"] and info["code_version"].startswith("sovkit") and info["device"]
    assert (tiny_run / "config.yaml").read_text().startswith("name: tiny")
    for stage in ("vae", "condition", "diffusion"):
        assert (tiny_run / f"loss_{stage}.png").stat().st_size > 1000
        assert (tiny_run / "checkpoints" / f"{stage}.pt").exists()
    lines = [json.loads(x) for x in (tiny_run / "losses.jsonl").read_text().splitlines()]
    assert {"stage", "step", "loss", "samples_per_s"} <= set(lines[0])


def test_tiny_learns_against_controls(tiny_run: Path, drives: dict[str, Path]) -> None:
    syn = Synthesizer.from_run(tiny_run)
    ds = PairedDataset(drives["heldout"])  # the other drive: other road realisation, other images
    rows = [ds.rows[j] for j in ds.indices]
    real = np.asarray(ds.tactile, dtype=np.float32)
    roads = [str(r["road_type"]) for r in rows]
    assert len(set(roads)) >= 3

    # 1. VAE: reconstruction error per channel well below the data's own spread (m/s²)
    speeds = speeds_of(rows)  # the condition speed
    recon = syn.reconstruct(real, speeds)  # residual target: the VAE sees window - its synchronous part
    rmse = np.sqrt(((recon - real) ** 2).mean(axis=(0, 2)))
    std = real.std(axis=(0, 2))
    assert np.all(rmse < 0.5 * std), (rmse, std)

    # 2. diffusion: the noise-prediction loss falls well below where it started
    losses = [
        json.loads(x)["loss"]
        for x in (tiny_run / "losses.jsonl").read_text().splitlines()
        if json.loads(x)["stage"] == "diffusion"
    ]
    assert np.mean(losses[-20:]) < 0.5 * np.mean(losses[:5]), (losses[:5], losses[-20:])

    # 3. conditioning carries information: the same model, same noise, conditions shuffled
    feats = syn.features([drives["heldout"] / r["image"] for r in rows])
    speed = torch.from_numpy(speeds_of(rows))
    perm = torch.randperm(len(rows), generator=torch.Generator().manual_seed(0))
    cond = syn.generate(feats, speed, seed=1)
    shuffled = syn.generate(feats[perm], speed[perm], seed=1)
    assert cond.shape == real.shape and np.isfinite(cond).all()
    m_cond = per_road_spectral_match(real, cond, roads)
    m_shuf = per_road_spectral_match(real, shuffled, roads)
    print("per-road spectral match, conditional", m_cond, "shuffled", m_shuf, "recon rmse", rmse, "std", std)
    assert np.mean(list(m_cond.values())) > np.mean(list(m_shuf.values())) + 0.01, (m_cond, m_shuf)


def test_sample_cli_writes_the_samples_contract(tiny_run: Path, drives: dict[str, Path], tmp_path: Path) -> None:
    import pyarrow.parquet as pq

    out = tmp_path / "samples"
    proc = subprocess.run(
        sov_cmd(
            "sample",
            str(tiny_run),
            "--dataset",
            str(drives["heldout"]),
            "--split",
            "train",
            "--limit",
            "6",
            "--steps",
            "5",
            "--max-plots",
            "2",
            "--out",
            str(out),
        ),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    arr = np.load(out / "samples.npy")
    assert arr.shape == (6, 3, 256) and arr.dtype == np.float32
    table = pq.read_table(out / "samples.parquet").to_pylist()
    assert len(table) == 6 and {"id", "road_type", "lighting", "split", "model", "sampler", "steps"} <= set(table[0])
    assert table[0]["sampler"] == "ddim" and table[0]["steps"] == 5 and table[0]["model"] == "vtsyn:tiny"
    assert sorted(p.name for p in (out / "plots").iterdir()) == ["sample_0000.png", "sample_0001.png"]
    image = next((drives["heldout"] / "images").rglob("*.jpg"))
    proc = subprocess.run(
        sov_cmd("sample", str(tiny_run), "--images", str(image), "--out", str(tmp_path / "x")),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 1 and "give --speed" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    proc = subprocess.run(
        sov_cmd(
            "sample",
            str(tiny_run),
            "--images",
            str(image),
            "--speed",
            "7",
            "--steps",
            "3",
            "--out",
            str(tmp_path / "y"),
        ),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    assert np.load(tmp_path / "y" / "samples.npy").shape == (1, 3, 256)


SMALL_VAE = """
name: small
threads: 1
data: {workers: 1}
vae:
  channels: [16, 16, 16, 16]
  strides: [2, 2, 2, 1]
  latent_channels: 4
  train: {epochs: 2, batch_size: 32, lr: 3.0e-3, checkpoint_every: 5}
"""


def test_resume_gives_the_same_next_losses(drives: dict[str, Path], tmp_path: Path) -> None:
    cfg = tmp_path / "small.yaml"
    cfg.write_text(SMALL_VAE)
    whole = train("vae", drives["train"], str(cfg), tmp_path / "a", quiet=True)
    part = train("vae", drives["train"], str(cfg), tmp_path / "b", stop_after=7, quiet=True)
    assert not part["vae"]["finished"] and part["vae"]["steps"] == 7
    train("vae", drives["train"], str(cfg), tmp_path / "b", resume=True, quiet=True)

    def losses(run: str) -> list[tuple[int, float]]:
        rows = [json.loads(x) for x in (tmp_path / run / "losses.jsonl").read_text().splitlines()]
        return [(r["step"], r["loss"]) for r in rows]

    assert whole["vae"]["steps"] == 22
    assert losses("b") == losses("a")  # bit-identical: optimizer, RNG, data order and BN stats restored
    a = torch.load(tmp_path / "a" / "checkpoints" / "vae.pt", weights_only=True)["model"]["vae"]
    b = torch.load(tmp_path / "b" / "checkpoints" / "vae.pt", weights_only=True)["model"]["vae"]
    assert all(torch.equal(a[k], b[k]) for k in a)
