"""Checkpoints that load with ``torch.load(weights_only=True)``: tensors, numbers, strings, lists, dicts.

One file per stage (``checkpoints/<stage>.pt``), replaced atomically: model (and EMA) weights,
optimizer state, step/epoch, the torch RNG states, the resolved config (YAML text), the
tactile scale and the dataset manifest's sha256. No pickled Python objects.

``load(path, device)`` puts the weights on ``device`` and keeps the RNG states on the CPU:
torch's ``set_rng_state`` and ``Generator.set_state`` take only a CPU ``ByteTensor``.
"""

from __future__ import annotations

import os
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sovkit.vtsyn.errors import CheckpointError, TrainingError


def rng_state(generator: torch.Generator) -> dict[str, Any]:
    """The RNG states a run uses: torch's global (CPU, CUDA) and the trainer's noise generator."""
    state: dict[str, Any] = {"torch": torch.get_rng_state(), "noise": generator.get_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any], generator: torch.Generator) -> None:
    """Restore :func:`rng_state` (states loaded onto any device go back to CPU byte tensors)."""
    torch.set_rng_state(_cpu_bytes(state["torch"]))
    generator.set_state(_cpu_bytes(state["noise"]))
    if "cuda" in state and torch.cuda.is_available():
        cuda = [_cpu_bytes(s) for s in state["cuda"]][: torch.cuda.device_count()]  # resumed on fewer GPUs
        torch.cuda.set_rng_state_all(cuda)


def _cpu_bytes(t: torch.Tensor) -> torch.Tensor:
    return t.detach().to("cpu", torch.uint8)


def seed_all(seed: int) -> None:
    """Seed python, numpy and torch (every process the same: noise is drawn for the global batch)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def save(path: Path, payload: dict[str, Any]) -> None:
    """Write a checkpoint atomically (tmp file + rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load(path: Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Read a checkpoint without unpickling arbitrary objects; tensors on ``map_location``, RNG states on the CPU."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        data: dict[str, Any] = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot load checkpoint ({exc})") from exc
    device = torch.device(map_location)
    if device.type == "cpu":
        return data
    return {k: v if k == "rng" else _to(v, device) for k, v in data.items()}


def _to(value: Any, device: torch.device) -> Any:
    """``value`` with every tensor in it (dicts, lists, tuples) moved to ``device``."""
    if isinstance(value, torch.Tensor):
        return value.to(device)
    if isinstance(value, dict):
        return {k: _to(v, device) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return type(value)(_to(v, device) for v in value)
    return value


def checkpoint_path(run: Path, stage: str) -> Path:
    return run / "checkpoints" / f"{stage}.pt"


def load_finished(run: Path, stage: str, manifest_sha: str) -> dict[str, Any]:
    """A finished stage's checkpoint, trained on this dataset (the next stage builds on it)."""
    path = checkpoint_path(run, stage)
    if not path.exists():
        raise TrainingError(f"{run}: no {stage} checkpoint; run `sov train {stage}` first")
    state = load(path)
    if not state["done"]:
        raise TrainingError(f"{path}: the {stage} stage is unfinished; continue it with --resume")
    if state["extra"].get("manifest_sha256") != manifest_sha:
        raise TrainingError(f"{path} was trained on another dataset")
    return state
