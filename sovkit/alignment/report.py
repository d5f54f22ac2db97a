"""``sov dataset stats`` and ``sov dataset plot``: Table I, rejections, a grid of pairs."""

from __future__ import annotations

import io
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from sovkit.alignment.dataset import PairedDataset, iter_sources


def stats(ds: PairedDataset) -> dict[str, Any]:
    """Counts for the paper's Table I, splits, rejections by reason, per-source odometry."""
    rejected: Counter[str] = Counter()
    keyframes = 0
    for _, src in iter_sources(ds.manifest):
        rejected.update(src.get("rejected", {}))
        keyframes += int(src.get("keyframes", 0))
    return {
        "pairs": len(ds),
        "table": ds.table_one(),
        "splits": dict(Counter(ds.rows[j]["split"] for j in ds.indices)),
        "keyframes": keyframes,
        "rejected": dict(rejected),
        "sources": {
            src.get("path") or src.get("name", key): {k: src[k] for k in ("sha256", "pairs", "odometry") if k in src}
            for key, src in iter_sources(ds.manifest)
        },
        "params": ds.manifest.get("params", {}),
    }


def format_stats(s: dict[str, Any]) -> str:
    """Table I as text, then rejections."""
    table = s["table"]
    lights = sorted({lt for row in table.values() for lt in row})
    head = f"{'road type':<12}" + "".join(f"{lt:>9}" for lt in lights) + f"{'total':>9}"
    lines = [f"{s['pairs']} pairs from {len(s['sources'])} logs ({s['keyframes']} keyframes)", "", head]
    for road in sorted(table):
        row = table[road]
        lines.append(f"{road:<12}" + "".join(f"{row.get(lt, 0):>9}" for lt in lights) + f"{sum(row.values()):>9}")
    totals = [sum(table[r].get(lt, 0) for r in table) for lt in lights]
    lines.append(f"{'total':<12}" + "".join(f"{t:>9}" for t in totals) + f"{sum(totals):>9}")
    lines += ["", "splits: " + ", ".join(f"{k} {v}" for k, v in sorted(s["splits"].items()))]
    if s["rejected"]:
        lines += ["rejected keyframes: " + ", ".join(f"{k} {v}" for k, v in sorted(s["rejected"].items()))]
    return "\n".join(lines)


def plot_pairs(ds: PairedDataset, out: Path, count: int = 12, seed: int = 0) -> list[Path]:
    """PNG grids: per pair the image, the window over distance and its spatial spectrum."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from PIL import Image

    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    picks = sorted(rng.choice(len(ds), size=min(count, len(ds)), replace=False).tolist()) if len(ds) else []
    params = ds.manifest.get("params", {})
    span = float(params.get("d_far", 20.0)) - float(params.get("d_near", 0.6))
    paths = []
    per_page = 4
    for page in range(0, len(picks), per_page):
        chunk = picks[page : page + per_page]
        fig, axes = plt.subplots(len(chunk), 3, figsize=(15, 3.2 * len(chunk)), squeeze=False)
        for ax_row, i in zip(axes, chunk, strict=True):
            item = ds[i]
            v_t0 = item.get("speed_t0_mps", float("nan"))  # nan: a dataset aligned before schema 3
            ax_row[0].imshow(Image.open(io.BytesIO(item["image"])))
            ax_row[0].set_title(
                f"#{item['id']} {item['road_type']}/{item['lighting']} {v_t0:.1f} m/s at t0", fontsize=9
            )
            ax_row[0].axis("off")
            tac = item["tactile"]
            x = np.arange(tac.shape[1]) * span / tac.shape[1] + float(params.get("d_near", 0.6))
            for c, name in enumerate(ds.manifest.get("channels", ["x", "y", "z"])):
                ax_row[1].plot(x, tac[c], lw=0.7, label=name)
                spec = np.abs(np.fft.rfft(tac[c] - tac[c].mean()))
                freq = np.fft.rfftfreq(tac.shape[1], d=span / tac.shape[1])
                ax_row[2].semilogy(freq[1:], spec[1:] + 1e-9, lw=0.7, label=name)
            ax_row[1].set_xlabel("distance ahead of the camera [m]")
            ax_row[1].set_ylabel("m/s²")
            ax_row[1].legend(fontsize=7, loc="upper right")
            ax_row[2].set_xlabel("spatial frequency [cycles/m]")
            ax_row[2].set_ylabel("|FFT|")
        fig.tight_layout()
        path = out / f"pairs-{page // per_page:02d}.png"
        fig.savefig(path, dpi=80)
        plt.close(fig)
        paths.append(path)
    return paths
