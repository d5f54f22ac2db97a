"""`sov train --nproc 2` (torchrun, gloo on CPU) against one process at the same global batch.

Why the first step agrees to float rounding: the VAE's BatchNorms are SyncBatchNorm1d
(statistics of the global batch, all-reduced; torch's SyncBatchNorm refuses CPU tensors),
every process draws the reparameterisation noise of the *global* batch from the same seed
and keeps its own rows, DistributedSampler's two halves together are the one-process batch,
and the global loss is the mean of the two equal-sized local means. What is left is the order
of float additions in the all-reduce: relative 1e-5 on the loss. Later steps add DDP's
gradient all-reduce (same rounding), so they stay within 1e-4.

The parameters are compared as a distance, against how far the one-process run itself moved
over its last three steps (the control), not as a sum: AdamW divides each gradient by its own
running magnitude, so a parameter whose gradient is zero in exact arithmetic takes steps made
of rounding noise. The attention's key-projection bias is one (softmax is invariant to a shift
of all scores for a query); it moved 1.5e-5 in one process against 8e-3 for the query and value
biases, and differed by as much between the runs. A CI run once saw the parameter sums differ
by 5e-5 relative from it. It is left out of the distance, everything else is in.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import torch  # the dev extra brings torch: this test never skips

from tests.conftest import sov_cmd
from tests.vtsyn_data import make_dataset

CONFIG = """
name: ddp-check
threads: 1
data: {workers: 0}
vae:
  channels: [16, 16, 16, 16]
  strides: [2, 2, 2, 1]
  latent_channels: 4
  train: {epochs: 1, batch_size: 32, lr: 3.0e-3, checkpoint_every: 100}
"""


def _train(ds: Path, cfg: Path, out: Path, nproc: int, steps: int = 4) -> tuple[list[float], dict[str, object]]:
    proc = subprocess.run(
        sov_cmd(
            "train",
            "vae",
            str(ds),
            "--config",
            str(cfg),
            "--out",
            str(out),
            "--nproc",
            str(nproc),
            "--stop-after",
            str(steps),
            "-q",
        ),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    losses = [json.loads(x)["loss"] for x in (out / "losses.jsonl").read_text().splitlines()]
    return losses, json.loads((out / "run.json").read_text())["stages"]["vae"]


def _params(out: Path) -> torch.Tensor:
    """Every float parameter and buffer of the saved VAE, flat, without the key-projection biases."""
    state = torch.load(out / "checkpoints" / "vae.pt", weights_only=True)["model"]["vae"]
    parts = []
    for name, tensor in state.items():
        if not tensor.is_floating_point():
            continue
        flat = tensor.double().flatten()
        if name.endswith("mha.in_proj_bias"):  # [query | key | value]: drop the key third
            e = flat.numel() // 3
            flat = torch.cat([flat[:e], flat[2 * e :]])
        parts.append(flat)
    return torch.cat(parts)


@pytest.mark.timeout(900)
def test_two_processes_match_one_at_the_same_global_batch(tmp_path_factory: pytest.TempPathFactory) -> None:
    tmp = tmp_path_factory.mktemp("ddp")
    ds = make_dataset(tmp_path_factory.getbasetemp() / "vtsyn-data", 5)
    cfg = tmp / "ddp.yaml"
    cfg.write_text(CONFIG)
    one, info1 = _train(ds, cfg, tmp / "one", 1)
    two, info2 = _train(ds, cfg, tmp / "two", 2)
    assert len(one) == len(two) == 4
    assert two[0] == pytest.approx(one[0], rel=1e-5)
    assert two == pytest.approx(one, rel=1e-4)
    assert info2["world_size"] == 2 and info1["world_size"] == 1
    sums = info2["param_checksums"]
    assert isinstance(sums, list) and len(sums) == 2 and sums[0] == sums[1]  # the ranks' parameters are in sync
    _train(ds, cfg, tmp / "one-step", 1, steps=1)
    p1, p2, control = _params(tmp / "one"), _params(tmp / "two"), _params(tmp / "one-step")
    moved = float((p1 - control).norm())
    apart = float((p2 - p1).norm())
    assert moved > 0.1, moved  # training moved the parameters (measured 2.7)
    assert apart < 1e-3 * moved, (apart, moved)  # measured 8e-5 of it
