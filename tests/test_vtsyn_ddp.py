"""`sov train --nnodes 2` (two torchrun launchers on 127.0.0.1, c10d rendezvous, gloo on CPU, one
process each) against one process at the same global batch, then resumed on one node.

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

import argparse
import json
import socket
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


def _losses(out: Path) -> list[float]:
    return [json.loads(x)["loss"] for x in (out / "losses.jsonl").read_text().splitlines()]


def _stage(out: Path) -> dict[str, object]:
    info: dict[str, object] = json.loads((out / "run.json").read_text())["stages"]["vae"]
    return info


def _args(ds: Path, cfg: Path, out: Path, steps: int, *more: str) -> list[str]:
    return sov_cmd("train", "vae", str(ds), "--config", str(cfg), "--out", str(out), "--stop-after", str(steps), "-q",
                   *more)  # fmt: skip


def _train(ds: Path, cfg: Path, out: Path, steps: int = 4, *more: str) -> tuple[list[float], dict[str, object]]:
    """One process, in this one (``sov train`` without torchrun: no process group, no torch import to pay)."""
    from sovkit.tools.cli import main

    assert main(_args(ds, cfg, out, steps, *more)[3:]) == 0
    return _losses(out), _stage(out)


def _two_nodes(ds: Path, cfg: Path, out: Path, steps: int) -> list[subprocess.Popen[str]]:
    """Two launcher processes, as on two nodes: torchrun's c10d rendezvous on 127.0.0.1, one process each."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    return [subprocess.Popen(_args(ds, cfg, out, steps, "--nnodes", "2", "--node-rank", str(k), "--rdzv-endpoint",
                                   f"127.0.0.1:{port}", "--rdzv-id", f"test-{port}"),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) for k in (0, 1)]  # fmt: skip


def _wait(nodes: list[subprocess.Popen[str]]) -> None:
    for node in nodes:
        _, err = node.communicate(timeout=600)
        assert node.returncode == 0, err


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
def test_two_nodes_match_one_process_at_the_same_global_batch_and_resume_on_one(
    tmp_path_factory: pytest.TempPathFactory,
) -> None:
    """The two-node run (2 x 1 process) stops after 2 steps and is resumed on one node for steps 3-4."""
    tmp = tmp_path_factory.mktemp("ddp")
    ds = make_dataset(tmp_path_factory.getbasetemp() / "vtsyn-data", 5)
    cfg = tmp / "ddp.yaml"
    cfg.write_text(CONFIG)
    half = tmp / "half.yaml"
    half.write_text(CONFIG.replace("batch_size: 32", "batch_size: 16"))
    nodes = _two_nodes(ds, cfg, tmp / "two", 2)
    try:
        one, info1 = _train(ds, cfg, tmp / "one")  # meanwhile, the one-process reference and the control
        _train(ds, half, tmp / "half", 4)
        _wait(nodes)
    finally:
        for node in nodes:
            if node.poll() is None:
                node.kill()
    info2 = _stage(tmp / "two")
    assert info2["world_size"] == 2 and info1["world_size"] == 1
    sums = info2["param_checksums"]
    assert isinstance(sums, list) and len(sums) == 2 and sums[0] == sums[1]  # the ranks' parameters are in sync
    assert len(_losses(tmp / "two")) == 2  # rank 0 alone logs and writes ...
    assert sorted(p.name for p in (tmp / "two" / "checkpoints").iterdir()) == ["vae.pt"]  # ... one checkpoint
    two, info3 = _train(ds, cfg, tmp / "two", 4, "--resume")  # on one node, one process
    assert info3["world_size"] == 1 and info3["steps"] == 4
    assert len(one) == len(two) == 4
    assert two[0] == pytest.approx(one[0], rel=1e-5)
    for k in range(1, 4):
        moved_loss = abs(one[k] - one[0])
        assert abs(two[k] - one[k]) < 2e-2 * moved_loss, (k, one, two)
    p1, p2, broken = _params(tmp / "one"), _params(tmp / "two"), _params(tmp / "half")
    apart = float((p2 - p1).norm())
    wrong = float((broken - p1).norm())
    assert wrong > 0.1, wrong  # the half-batch run does train differently (measured ~1)
    assert apart < 0.1 * wrong, (apart, wrong)


def test_launch_lines() -> None:
    """``--nproc N`` on one node is torchrun --standalone; ``--nnodes`` a c10d rendezvous; launch options stay out."""
    from sovkit.errors import ConfigError
    from sovkit.tools.cmd_train import torchrun_command

    def line(*argv: str, **opts: object) -> list[str]:
        args = {"nproc": 1, "nnodes": 1, "node_rank": 0, "rdzv_endpoint": None, "rdzv_id": "sov-train", **opts}
        return torchrun_command(argparse.Namespace(**args), ["train", "vae", "ds", *argv, "--out", "r"])

    tail = ["-m", "sovkit.tools.cli", "train", "vae", "ds", "--out", "r"]
    assert line("--nproc", "4", nproc=4)[3:] == ["--nproc-per-node=4", "--standalone", *tail]
    many = line("--nnodes=2", "--node-rank", "1", "--rdzv-endpoint", "h:29400", nnodes=2, node_rank=1,
                rdzv_endpoint="h:29400")  # fmt: skip
    assert many[3:] == ["--nproc-per-node=1", "--nnodes=2", "--node-rank=1", "--rdzv-backend=c10d",
                        "--rdzv-endpoint=h:29400", "--rdzv-id=sov-train", *tail]  # fmt: skip
    with pytest.raises(ConfigError, match="--rdzv-endpoint HOST:PORT"):
        line(nnodes=2)
    with pytest.raises(ConfigError, match=r"--node-rank 2: need 0\.\.1"):
        line(nnodes=2, node_rank=2, rdzv_endpoint="h:1")
