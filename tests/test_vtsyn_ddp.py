"""`sov train --nproc 2` (torchrun, gloo on CPU) against one process at the same global batch.

Why the first step agrees to float rounding: the VAE's BatchNorms are SyncBatchNorm1d
(statistics of the global batch, all-reduced; torch's SyncBatchNorm refuses CPU tensors),
every process draws the reparameterisation noise of the *global* batch from the same seed
and keeps its own rows, DistributedSampler's two halves together are the one-process batch,
and the global loss is the mean of the two equal-sized local means. What is left is the order
of float additions in the all-reduce: relative 1e-5 on the loss. Later steps add DDP's
gradient all-reduce (same rounding), so they stay within 1e-4.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
import torch  # noqa: F401  (the dev extra brings torch: this test never skips)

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


def _train(ds: Path, cfg: Path, out: Path, nproc: int) -> tuple[list[float], dict[str, object]]:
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
            "4",
            "-q",
        ),
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr
    losses = [json.loads(x)["loss"] for x in (out / "losses.jsonl").read_text().splitlines()]
    return losses, json.loads((out / "run.json").read_text())["stages"]["vae"]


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
    assert sums[0] == pytest.approx(info1["param_checksums"][0], rel=1e-5)  # type: ignore[index]
