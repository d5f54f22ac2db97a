"""Train / load the road-type CNN on real or synthetic windows (the downstream task of Table III)."""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

from sovkit.vtsyn.baselines.config import ModelsConfig
from sovkit.vtsyn.eval.classifier import RoadCNN
from sovkit.vtsyn.eval.samples_io import Samples


def load_classifier(run: Path, device: str = "cpu") -> tuple[RoadCNN, list[str]]:
    """A finished ``sov train classifier`` run -> (model in eval mode on ``device``, class names)."""
    import torch

    from sovkit.vtsyn.baselines.generate import load_state

    cfg, state = load_state(run, "classifier", torch.device(device))
    classes = list(state["extra"]["classes"])  # type: ignore[index]
    model = RoadCNN(cfg.classifier, len(classes)).to(device)
    model.load_state_dict(state["model"]["classifier"])  # type: ignore[index]
    return model.eval(), classes


def train_on(s: Samples, cfg: ModelsConfig, dataset: Path, *, out: Path | None, source: str, quiet: bool,
             classes: Sequence[str] | None = None) -> tuple[RoadCNN, list[str]]:  # fmt: skip
    """Train the CNN on ``s`` (labels: each row's road_type) into the run ``out`` (a temporary one if None)."""
    from sovkit.vtsyn.baselines.train import fit_classifier, open_run
    from sovkit.vtsyn.training.distributed import shutdown

    labels = [str(r.get("road_type") or "") for r in s.rows]
    names = list(classes) if classes is not None else sorted({lab for lab in labels if lab})
    with tempfile.TemporaryDirectory() as tmp:
        run, ctx = open_run(cfg, dataset, out if out is not None else Path(tmp) / "clf", "classifier", True)
        try:
            model = fit_classifier(s.windows, labels, names, cfg=cfg, run=run, ctx=ctx, source=source, quiet=quiet)
        finally:
            shutdown()
    return model, names
