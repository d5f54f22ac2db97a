"""A run directory a person can read without the code (DESIGN.md "Training run").

```
RUN/
  config.yaml        the resolved configuration
  run.json           dataset + manifest sha256, tactile scale, condition weights used, code version, device, stages
  losses.jsonl       one line per logged step: stage, step, epoch, loss, lr, samples_per_s
  loss_<stage>.png   loss curves
  checkpoints/<stage>.pt
```
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sovkit import __version__
from sovkit.alignment.dataset import sha256_file
from sovkit.vtsyn.errors import CheckpointError


class Run:
    """Files of one run; only the main process (rank 0) writes."""

    def __init__(self, root: str | Path, writer: bool = True) -> None:
        self.root = Path(root)
        self.writer = writer

    @property
    def info_path(self) -> Path:
        return self.root / "run.json"

    def info(self) -> dict[str, Any]:
        if not self.info_path.exists():
            return {}
        data: dict[str, Any] = json.loads(self.info_path.read_text())
        return data

    def update(self, **fields: Any) -> None:
        """Merge ``fields`` into run.json (dicts one level deep)."""
        if not self.writer:
            return
        info = self.info()
        for k, v in fields.items():
            info[k] = {**info[k], **v} if isinstance(v, dict) and isinstance(info.get(k), dict) else v
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.info_path.with_suffix(".tmp")
        tmp.write_text(json.dumps(info, indent=2))
        os.replace(tmp, self.info_path)

    def start(self, config_text: str, dataset: str | Path, device: str, manifest_sha: str | None = None) -> None:
        """Write config.yaml and the run's identity; one dataset (directory or its shards) and one config per run."""
        if manifest_sha is None:
            manifest_sha = sha256_file(Path(dataset) / "manifest.json")
        info = self.info()
        if info and info.get("dataset_manifest_sha256") != manifest_sha:
            raise CheckpointError(f"{self.root} was trained on another dataset (manifest sha256 differs)")
        old = self.root / "config.yaml"
        if old.exists() and old.read_text() != config_text:
            raise CheckpointError(f"{self.root}: config.yaml differs from the config given; use a new --out")
        if not self.writer:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        old.write_text(config_text)
        self.update(
            dataset=str(Path(dataset).resolve()) if isinstance(dataset, Path) else dataset,
            dataset_manifest_sha256=manifest_sha,
            code_version=f"sovkit {__version__}",
            device=device,
        )

    def log(self, record: dict[str, Any]) -> None:
        if self.writer:
            with (self.root / "losses.jsonl").open("a") as f:
                f.write(json.dumps(record) + "\n")

    def losses(self, stage: str) -> list[dict[str, Any]]:
        path = self.root / "losses.jsonl"
        if not path.exists():
            return []
        rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
        return [r for r in rows if r["stage"] == stage]

    def truncate_log(self, stage: str, after_step: int) -> None:
        """Drop a stage's lines past ``after_step`` (logged after the checkpoint a resume starts from)."""
        path = self.root / "losses.jsonl"
        if not self.writer or not path.exists():
            return
        keep = [
            line
            for line in path.read_text().splitlines()
            if line.strip() and not ((r := json.loads(line))["stage"] == stage and r["step"] > after_step)
        ]
        path.write_text("".join(line + "\n" for line in keep))

    def plot(self, stage: str) -> Path | None:
        """loss_<stage>.png: loss per step (log scale) with a running mean."""
        rows = self.losses(stage)
        if not self.writer or not rows:
            return None
        import matplotlib as mpl

        mpl.use("Agg")
        import matplotlib.pyplot as plt
        import numpy as np

        steps = np.array([r["step"] for r in rows])
        loss = np.array([r["loss"] for r in rows])
        fig, ax = plt.subplots(figsize=(6, 3.5))
        ax.plot(steps, loss, lw=0.6, alpha=0.5, label="loss")
        k = max(1, len(loss) // 20)
        if len(loss) > k:
            ax.plot(steps[k - 1 :], np.convolve(loss, np.ones(k) / k, mode="valid"), lw=1.5, label=f"mean of {k}")
        ax.set(xlabel="step", ylabel="loss", title=f"{stage} ({self.root.name})", yscale="log")
        ax.legend()
        fig.tight_layout()
        out = self.root / f"loss_{stage}.png"
        fig.savefig(out, dpi=100)
        plt.close(fig)
        return out
