"""The trainer's data path (issue 31, item 2): one loader per run, host syncs every log_every steps,
autocast and torch.compile as config switches, all checked on the CPU."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
import torch
from torch import nn
from torch.utils.data import Dataset

from sovkit.errors import ConfigError
from sovkit.vtsyn.errors import TrainingError
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.config import OptimConfig, TrainerConfig
from sovkit.vtsyn.training.data import EpochLoader, make_loader
from sovkit.vtsyn.training.distributed import Context, make_context
from sovkit.vtsyn.training.loop import fit
from sovkit.vtsyn.training.rundir import Run


class Regression(nn.Module):
    """A linear least-squares objective that records the dtype its layer computed in (autocast or not)."""

    def __init__(self, nan_at: int | None = None) -> None:
        super().__init__()
        torch.manual_seed(0)
        self.lin = nn.Linear(8, 4)
        self.dtypes: set[torch.dtype] = set()
        self.calls, self.nan_at = 0, nan_at

    def forward(self, batch: dict[str, torch.Tensor], noise: Any) -> torch.Tensor:
        self.calls += 1
        y = self.lin(batch["x"] + 0.01 * noise.randn(*batch["x"].shape))
        self.dtypes.add(y.dtype)
        loss = ((y.float() - batch["y"]) ** 2).mean()
        return loss * float("nan") if self.calls == self.nan_at else loss


def _batches(epoch: int, skip: int) -> list[dict[str, torch.Tensor]]:
    g = torch.Generator().manual_seed(epoch)
    return [{"x": torch.randn(4, 8, generator=g), "y": torch.randn(4, 4, generator=g)} for _ in range(4)][skip:]


def _fit(tmp: Path, model: nn.Module, ctx: Context, log_every: int = 1) -> tuple[Any, list[dict[str, Any]]]:
    opt = OptimConfig(epochs=2, batch_size=4, lr=0.05, log_every=log_every, checkpoint_every=1000)
    tmp.mkdir()
    run = Run(tmp)
    result = fit("reg", model, ctx, opt, batches=_batches, steps_per_epoch=4, run=run, save={"reg": model},
                 extra={}, config_text="name: reg\n", quiet=True)  # fmt: skip
    return result, run.losses("reg")


def _cpu(amp: torch.dtype | None = None, **kw: Any) -> Context:
    return Context(torch.device("cpu"), amp, seed=0, quiet=True, **kw)


@pytest.fixture(scope="module")
def plain(tmp_path_factory: pytest.TempPathFactory) -> tuple[Any, list[dict[str, Any]]]:
    """The reference: fp32, not compiled, a host sync and a log line every step."""
    return _fit(tmp_path_factory.mktemp("plain") / "run", Regression(), _cpu())


def test_host_syncs_every_log_every_steps_and_the_nan_step_is_still_named(tmp_path: Path, plain: Any) -> None:
    one, per_step = plain
    every, every_step = _fit(tmp_path / "every", Regression(), _cpu(), log_every=3)
    assert [r["step"] for r in every_step] == [3, 6, 8]  # log_every and the stage's last step
    assert [r["step"] for r in per_step] == list(range(1, 9))
    by_step = {r["step"]: r["loss"] for r in per_step}
    assert [r["loss"] for r in every_step] == [by_step[3], by_step[6], by_step[8]]  # deferred, not different
    assert every.first_loss == one.first_loss == by_step[1] and every.last_loss == one.last_loss
    with pytest.raises(TrainingError, match=r"reg: loss is nan at step 2 \(epoch 0\)"):
        _fit(tmp_path / "nan", Regression(nan_at=2), _cpu(), log_every=4)  # found at the sync after step 4


def test_autocast_switch_on_the_cpu(tmp_path: Path, plain: Any) -> None:
    assert os.environ.get("WORLD_SIZE") is None
    dtype = {p: make_context(TrainerConfig(device="cpu", precision=p)).amp_dtype  # type: ignore[arg-type]
             for p in ("auto", "fp32", "bf16", "fp16")}  # fmt: skip
    assert dtype == {"auto": None, "fp32": None, "bf16": torch.bfloat16, "fp16": torch.float16}
    model = Regression()
    bf16, _ = _fit(tmp_path / "bf16", model, _cpu(torch.bfloat16))
    state = ckpt.load(ckpt.checkpoint_path(tmp_path / "bf16", "reg"))
    assert model.dtypes == {torch.bfloat16}  # the layer ran under bf16 autocast
    assert all(v.dtype == torch.float32 for v in state["model"]["reg"].values())  # the weights stay fp32
    assert not state["scaler"]  # no GradScaler for bf16 (fp16 has one)
    fp32 = plain[0]
    assert bf16.first_loss != fp32.first_loss  # reduced precision did run ...
    assert bf16.first_loss == pytest.approx(fp32.first_loss, rel=2e-2)  # ... to bf16's ~3 digits
    assert bf16.last_loss == pytest.approx(fp32.last_loss, rel=5e-2)


def test_compile_switch_traces_the_objective_and_trains_the_same(tmp_path: Path, plain: Any) -> None:
    with pytest.raises(ConfigError, match="compile_backend 'no-such-backend'"):
        make_context(TrainerConfig(device="cpu", compile=True, compile_backend="no-such-backend"))
    ctx = make_context(TrainerConfig(device="cpu", compile=True, compile_backend="eager"))
    assert isinstance(ctx.wrap(Regression()), torch._dynamo.eval_frame.OptimizedModule)
    compiled, _ = _fit(tmp_path / "compiled", Regression(), ctx)
    assert compiled.first_loss == pytest.approx(plain[0].first_loss, rel=1e-6)
    assert compiled.last_loss == pytest.approx(plain[0].last_loss, rel=1e-5)


class WorkerPids(Dataset[dict[str, torch.Tensor]]):
    """``ds[[i, j]]`` -> the indices and the pid of the process that made the batch."""

    def __len__(self) -> int:
        return 24

    def __getitem__(self, items: list[int]) -> dict[str, torch.Tensor]:  # type: ignore[override]
        return {"position": torch.tensor(items), "pid": torch.tensor([os.getpid()])}


def test_one_loader_per_run_keeps_its_workers_and_the_epochs_order() -> None:
    ds = WorkerPids()
    loader = EpochLoader(ds, 4, seed=3, workers=1)
    pids = set()
    for epoch, skip in ((0, 0), (1, 2), (2, 0)):
        got = list(loader(epoch, skip))
        want = list(make_loader(ds, len(ds), 4, seed=3, epoch=epoch, skip=skip))
        assert [b["position"].tolist() for b in got] == [b["position"].tolist() for b in want]  # same batches
        pids |= {int(b["pid"]) for b in got}
    assert len(pids) == 1 and os.getpid() not in pids  # one worker process, started once, for every epoch
    assert loader.loader.persistent_workers and not loader.loader.pin_memory
