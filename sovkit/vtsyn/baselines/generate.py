"""Synthesis from a finished baseline run: image files (+ speed) -> windows [N, 3, L] float32 in m/s²."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import numpy.typing as npt
import torch
from torch import nn

from sovkit.vtsyn.baselines import cgan, cvae, diffwave
from sovkit.vtsyn.baselines.config import ModelsConfig
from sovkit.vtsyn.errors import CheckpointError
from sovkit.vtsyn.models.condition import ImageEncoder
from sovkit.vtsyn.models.diffusion import GaussianDiffusion
from sovkit.vtsyn.training import checkpoint as ckpt
from sovkit.vtsyn.training.data import decode_image, images_to_tensor
from sovkit.vtsyn.training.transform import TactileTransform


def finished_state(run: Path, stage: str, device: torch.device) -> dict[str, object]:
    """A finished checkpoint of ``run``."""
    state = ckpt.load(ckpt.checkpoint_path(run, stage), device)
    if not state.get("done"):
        raise CheckpointError(f"{run}: the {stage} stage is unfinished; finish it with --resume")
    return state


def load_state(run: Path, stage: str, device: torch.device) -> tuple[ModelsConfig, dict[str, object]]:
    """A finished checkpoint of a classifier or baseline stage and the models config stored in it."""
    import yaml

    from sovkit.configtools import build

    state = finished_state(run, stage, device)
    return build(ModelsConfig, yaml.safe_load(str(state["config"]))), state


@dataclass
class BaselineSynth:
    """The frozen pieces of a baseline run."""

    kind: str
    cfg: ModelsConfig
    encoder: ImageEncoder
    model: nn.Module
    transform: TactileTransform
    length: int
    device: torch.device
    schedule: GaussianDiffusion = field(init=False)  # DiffWave's, on ``device`` (made once, not per batch)

    def __post_init__(self) -> None:
        self.schedule = diffwave.schedule(self.cfg.diffwave).to(self.device)

    @classmethod
    def from_run(cls, run: str | Path, kind: str, device: str | torch.device = "cpu") -> BaselineSynth:
        from sovkit.vtsyn.baselines.train import build_generator

        root, dev = Path(run), torch.device(device)
        cfg, state = load_state(root, kind, dev)
        cond = finished_state(root, "condition", dev)  # may be a copy of a vtSyn run's (its config)
        extra: dict[str, object] = state["extra"]  # type: ignore[assignment]
        length = int(extra["length"])  # type: ignore[call-overload]
        model, _, _ = build_generator(kind, cfg, length)
        model.load_state_dict(state["model"]["model"])  # type: ignore[index]
        encoder = ImageEncoder(cfg.condition.dim)
        encoder.load_state_dict(cond["model"]["encoder"])  # type: ignore[index]
        transform = TactileTransform.from_state(extra)
        return cls(kind, cfg, encoder.to(dev).eval(), model.to(dev).eval(), transform, length, dev)

    @torch.no_grad()
    def features(self, images: Sequence[str | Path], batch: int = 64) -> torch.Tensor:
        """Image files -> condition features [N, dim] (the crop and size the run was trained with)."""
        d, out = self.cfg.data, []
        for i in range(0, len(images), batch):
            arr = np.stack([decode_image(p, d.crop_top, d.image_size) for p in images[i : i + batch]])
            out.append(self.encoder(images_to_tensor(arr).to(self.device)).float())
        return torch.cat(out) if out else torch.zeros(0, self.cfg.condition.dim, device=self.device)

    @torch.no_grad()
    def generate(self, features: torch.Tensor, speed: torch.Tensor, *, seed: int = 0,
                 batch: int = 256) -> npt.NDArray[np.float32]:  # fmt: skip
        """Features [N, dim] and speeds [N] m/s -> windows [N, 3, L] float32 in m/s²."""
        gen = torch.Generator(self.device).manual_seed(seed)
        out = []
        for i in range(0, len(features), batch):
            f = features[i : i + batch].to(self.device)
            v = speed[i : i + batch].to(self.device, torch.float32)
            if self.kind == "cgan":
                x = cgan.generate(self.model, f, v, gen)  # type: ignore[arg-type]
            elif self.kind == "cvae":
                x = cvae.generate(self.model, f, v, gen)  # type: ignore[arg-type]
            else:
                x = diffwave.generate(self.model, self.schedule, f, v, length=self.length, generator=gen)  # type: ignore[arg-type]
            rng = np.random.default_rng([seed, i])  # the template's wheel phase (target: residual)
            out.append(self.transform.from_model(x.float().cpu().numpy(), v.cpu().numpy(), rng))
        return np.concatenate(out).astype(np.float32) if out else np.zeros((0, 3, self.length), np.float32)
