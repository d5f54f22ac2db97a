"""Checkpoints that load with ``torch.load(weights_only=True)``: tensors, numbers, strings, lists, dicts.

One file per stage (``checkpoints/<stage>.pt``), replaced atomically: model (and EMA) weights,
optimizer state, step/epoch, the torch RNG states, the resolved config (YAML text), the
tactile scale and the dataset manifest's sha256. No pickled Python objects.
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
    torch.set_rng_state(state["torch"])
    generator.set_state(state["noise"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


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
    """Read a checkpoint without unpickling arbitrary objects."""
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint")
    try:
        data: dict[str, Any] = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:
        raise CheckpointError(f"{path}: cannot load checkpoint ({exc})") from exc
    return data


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
