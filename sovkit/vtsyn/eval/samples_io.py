"""Samples of a run for a dataset split (DESIGN.md "Samples"): made by the run's model, or read from a folder.

``samples.npy`` float32 [N, 3, L] in m/s² + ``samples.parquet`` (id, road_type, lighting,
split, model, sampler, steps, ...). A RUN given to ``sov evaluate`` is either a training run
(vtSyn or a baseline; its ``run.json`` says which) or such a samples folder.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.dataset import PairedDataset
from sovkit.vtsyn.baselines.config import KINDS
from sovkit.vtsyn.errors import EvaluationError

if TYPE_CHECKING:
    from sovkit.vtsyn.sampling.cache import SynthCache


@dataclass
class Samples:
    """Synthetic windows and their rows (one per window, joinable to the dataset by ``id``)."""

    windows: npt.NDArray[np.float32]
    rows: list[dict[str, Any]]

    def split(self, name: str) -> Samples:
        keep = [i for i, r in enumerate(self.rows) if r.get("split") == name]
        return Samples(self.windows[keep], [self.rows[i] for i in keep])


def read_samples(folder: str | Path) -> Samples:
    """Read a samples folder."""
    import pyarrow.parquet as pq

    root = Path(folder)
    if not (root / "samples.npy").is_file() or not (root / "samples.parquet").is_file():
        raise EvaluationError(f"{root}: no samples.npy + samples.parquet")
    windows = np.load(root / "samples.npy").astype(np.float32)
    rows = pq.read_table(root / "samples.parquet").to_pylist()
    if windows.ndim != 3 or len(windows) != len(rows):
        raise EvaluationError(f"{root}: samples.npy {windows.shape} does not match {len(rows)} rows of samples.parquet")
    return Samples(windows, rows)


def run_kind(run: Path) -> str:
    """'samples', a baseline kind, or 'vtsyn'."""
    if (run / "samples.npy").exists():
        return "samples"
    info = json.loads((run / "run.json").read_text()) if (run / "run.json").exists() else None
    if info is None:
        raise EvaluationError(f"{run}: neither a run directory (run.json) nor a samples folder (samples.npy)")
    kind = str(info.get("model", "vtsyn"))
    if kind == "classifier":
        raise EvaluationError(f"{run} is a classifier run, not a generator")
    if kind not in (*KINDS, "vtsyn"):
        raise EvaluationError(f"{run}: unknown model {kind!r} in run.json")
    return kind


def synthesize(run: Path, dataset: Path, split: str, *, seed: int = 0, device: str = "cpu",
               sampler: str | None = None, steps: int | None = None, eta: float | None = None,
               shuffle: npt.NDArray[np.int64] | None = None, cache: SynthCache | None = None) -> Samples:  # fmt: skip
    """Windows the run's model makes for every pair of ``split`` (from the pair's image and condition speed).

    ``sampler``/``steps``/``eta`` override a vtSyn run's ``sample`` section (DDPM runs all T steps);
    ``shuffle`` (a permutation of the split's pairs) gives pair i the image condition of pair
    ``shuffle[i]`` and keeps its own speed: the shuffled-condition control. ``cache`` (a vtSyn run):
    the run loaded and its image features computed once for every call that shares it.
    """
    import torch

    from sovkit.vtsyn.training.transform import speeds_of

    kind = run_kind(run)
    ds = PairedDataset(dataset, split)
    rows = [ds.rows[j] for j in ds.indices]
    paths = [dataset / r["image"] for r in rows]
    speed = torch.from_numpy(speeds_of(rows))
    if kind == "vtsyn":
        from sovkit.vtsyn.sampling.cache import SynthCache

        cache = cache or SynthCache(device)
        syn = cache.synthesizer(run)
        sc = syn.cfg.sample
        sampler = sampler or sc.sampler
        steps = syn.diffusion.steps if sampler == "ddpm" else int(steps or sc.steps)
        eta = sc.eta if eta is None else eta
        feats = cache.features(run, paths)
        if shuffle is not None:
            feats = feats[torch.from_numpy(shuffle)]
        w = syn.generate(feats, speed, sampler=sampler, steps=steps, guidance=sc.guidance, eta=eta, seed=seed)
        meta = {"model": f"vtsyn:{syn.cfg.name}", "sampler": sampler, "steps": steps, "guidance": sc.guidance,
                "eta": eta}  # fmt: skip
    else:
        from sovkit.vtsyn.baselines.generate import BaselineSynth

        b = BaselineSynth.from_run(run, kind, device)
        feats = b.features(paths)
        if shuffle is not None:
            feats = feats[torch.from_numpy(shuffle)]
        w = b.generate(feats, speed, seed=seed)
        steps = b.cfg.diffwave.steps if kind == "diffwave" else 1
        meta = {"model": f"{kind}:{b.cfg.name}", "sampler": "ddpm" if kind == "diffwave" else "direct", "steps": steps}
    return Samples(w, [{**r, **meta} for r in rows])
