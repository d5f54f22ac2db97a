"""The samples contract (DESIGN.md "Samples"): samples.npy [N, 3, L] m/s² + samples.parquet + PNGs."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.dataset import CHANNELS

COLUMNS = (
    "id",
    "road_type",
    "lighting",
    "split",
    "model",
    "sampler",
    "steps",
    "guidance",
    "image",
    "speed_t0_mps",
    "speed_mps",
)


def write_samples(
    out: Path,
    windows: npt.NDArray[np.float32],
    rows: Sequence[dict[str, Any]],
    *,
    model: str,
    sampler: str,
    steps: int,
    guidance: float,
) -> None:
    """samples.npy and samples.parquet (one row per window, joinable to the dataset by ``id``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    np.save(out / "samples.npy", windows.astype(np.float32))
    table = {
        "id": [r.get("id") for r in rows],
        "road_type": [r.get("road_type") for r in rows],
        "lighting": [r.get("lighting") for r in rows],
        "split": [r.get("split") for r in rows],
        "model": [model] * len(rows),
        "sampler": [sampler] * len(rows),
        "steps": [steps] * len(rows),
        "guidance": [guidance] * len(rows),
        "image": [str(r.get("image", "")) for r in rows],
        "speed_t0_mps": [float(r.get("speed_t0_mps", np.nan)) for r in rows],  # the model's speed input
        "speed_mps": [float(r.get("speed_mps", np.nan)) for r in rows],  # future-window mean, not an input
    }
    pq.write_table(pa.table(table), out / "samples.parquet")


def plot_samples(
    out: Path,
    windows: npt.NDArray[np.float32],
    rows: Sequence[dict[str, Any]],
    real: npt.NDArray[np.float32] | None,
    max_plots: int,
) -> list[Path]:
    """One PNG per window (at most ``max_plots``): three axes over distance, real beside synthetic."""
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    (out / "plots").mkdir(parents=True, exist_ok=True)
    for i in range(min(max_plots, len(windows))):
        cols = 1 if real is None else 2
        fig, axes = plt.subplots(3, cols, figsize=(5 * cols, 5), sharex=True, squeeze=False)
        x = np.arange(windows.shape[2])
        for c, name in enumerate(CHANNELS):
            series = [("synthetic", windows[i, c])] + ([] if real is None else [("real", real[i, c])])
            for k, (label, y) in enumerate(series[::-1] if real is not None else series):
                ax = axes[c, k]
                ax.plot(x, y, lw=0.7, color="C1" if label == "synthetic" else "C0")
                ax.set_ylabel(f"{name} m/s²", fontsize=8)
                if c == 0:
                    ax.set_title(label, fontsize=9)
        r = rows[i]
        fig.suptitle(f"id {r.get('id')}  {r.get('road_type')} / {r.get('lighting')}  {r.get('speed_mps', 0):.1f} m/s")
        for ax in axes[-1]:
            ax.set_xlabel("point on the distance grid")
        fig.tight_layout()
        path = out / "plots" / f"sample_{i:04d}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths
