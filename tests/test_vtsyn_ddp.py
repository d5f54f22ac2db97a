"""`sov train --nproc 2` (torchrun, gloo on CPU) against one process at the same global batch.

Why the first step agrees to float rounding: the VAE's BatchNorms are SyncBatchNorm1d
(statistics of the global batch, all-reduced; torch's SyncBatchNorm refuses CPU tensors),
every process draws the reparameterisation noise of the *global* batch from the same seed
and keeps its own rows, DistributedSampler's two halves together are the one-process batch,
and the global loss is the mean of the two equal-sized local means. What is left is the order
of float additions in the all-reduce: relative 1e-5 on the loss. Later steps add DDP's
gradient all-reduce (same rounding).

How close is close enough is measured in the same run, not a number tuned to pass: the rounding
left after step 0 is amplified by AdamW, which divides each gradient by its own running magnitude,
so a parameter whose gradient is zero in exact arithmetic (the attention's key-projection bias:
softmax ignores a shift of all of a query's scores) takes steps made of rounding noise, and which
parameters sit near such ties depends on the CPU's kernels. This machine sees the 1- and 2-process
losses agree to 5e-7 relative; CI runs have seen 3e-4 (a different CPU) and parameter sums 5e-5
apart. So the later losses are compared with how far the loss itself moved (CI's 3e-4 is 2e-4 of
that; asserted < 2e-2), and the parameters with a run that makes the mistake a broken DDP would make,
one process training on half the global batch (each rank's own half, gradients not averaged):
the two-process run must be at least ten times closer to the one-process run than that one.
Measured here: 1.3e-5 of the distance the one-process run moved.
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
    for k in range(1, 4):
        moved_loss = abs(one[k] - one[0])
        assert abs(two[k] - one[k]) < 2e-2 * moved_loss, (k, one, two)
    assert info2["world_size"] == 2 and info1["world_size"] == 1
    sums = info2["param_checksums"]
    assert isinstance(sums, list) and len(sums) == 2 and sums[0] == sums[1]  # the ranks' parameters are in sync
    half = tmp / "half.yaml"
    half.write_text(CONFIG.replace("batch_size: 32", "batch_size: 16"))
    _train(ds, half, tmp / "half", 1)
    p1, p2, broken = _params(tmp / "one"), _params(tmp / "two"), _params(tmp / "half")
    apart = float((p2 - p1).norm())
    wrong = float((broken - p1).norm())
    assert wrong > 0.1, wrong  # the half-batch run does train differently (measured ~1)
    assert apart < 0.1 * wrong, (apart, wrong)
