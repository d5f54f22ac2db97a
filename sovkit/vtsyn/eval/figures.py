"""PNG figures (matplotlib, Agg): windows per road (paper Figs. 6-7), spectra, amplitude ranges (Fig. 8), confusions."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.dataset import CHANNELS
from sovkit.vtsyn.eval.spectra import magnitude_spectrum

Windows = npt.NDArray[np.float32]


def _plt() -> Any:
    import matplotlib as mpl

    mpl.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _first_of_each(roads: Sequence[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for i, r in enumerate(roads):
        out.setdefault(r, i)
    return dict(sorted(out.items()))


def windows_figure(path: Path, real: Windows, models: dict[str, Windows], roads: Sequence[str], channel: int) -> Path:
    """Rows: road types; columns: real and every model; one window (the road's first pair) of ``channel``."""
    plt = _plt()
    picks = _first_of_each(roads)
    cols = {"real": real, **models}
    fig, axes = plt.subplots(len(picks), len(cols), figsize=(2.6 * len(cols), 1.6 * len(picks)), squeeze=False,
                             sharex=True, sharey="row")  # fmt: skip
    for i, (road, j) in enumerate(picks.items()):
        for k, (name, w) in enumerate(cols.items()):
            ax = axes[i, k]
            ax.plot(w[j, channel], lw=0.6, color="C0" if name == "real" else f"C{k}")
            if i == 0:
                ax.set_title(name, fontsize=9)
            if k == 0:
                ax.set_ylabel(f"{road}\nm/s²", fontsize=8)
            ax.locator_params(nbins=3)
            ax.tick_params(labelsize=7)
    fig.suptitle(f"{CHANNELS[channel]} acceleration: real and synthetic windows for the same image", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def spectra_figure(path: Path, real: Windows, models: dict[str, Windows], roads: Sequence[str]) -> Path:
    """Mean |rfft| (mean removed) per road type and channel: real against every model, log scale."""
    plt = _plt()
    labels = np.asarray(roads)
    names = sorted(set(roads))
    fig, axes = plt.subplots(len(names), 3, figsize=(10, 1.8 * len(names)), squeeze=False, sharex=True)
    for i, road in enumerate(names):
        sel = labels == road
        for c in range(3):
            ax = axes[i, c]
            for k, (name, w) in enumerate({"real": real, **models}.items()):
                ax.semilogy(magnitude_spectrum(w[sel, c]).mean(0) + 1e-9, lw=0.8, color=f"C{k}", label=name)
            if i == 0:
                ax.set_title(CHANNELS[c], fontsize=9)
            if c == 0:
                ax.set_ylabel(road, fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0, -1].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("rfft bin (cycles per window)", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def amplitude_figure(path: Path, real: Windows, models: dict[str, Windows], roads: Sequence[str]) -> Path:
    """Box plots of each window's amplitude range (max - min) per road type and channel, real and every model."""
    plt = _plt()
    labels = np.asarray(roads)
    names, cols = sorted(set(roads)), {"real": real, **models}
    width = 0.8 / len(cols)
    fig, axes = plt.subplots(3, 1, figsize=(max(6, 1.3 * len(names) * len(cols) ** 0.5), 8), squeeze=False)
    for c in range(3):
        ax = axes[c, 0]
        for k, (name, w) in enumerate(cols.items()):
            rng = w[:, c].max(axis=1) - w[:, c].min(axis=1)
            pos = np.arange(len(names)) + (k - (len(cols) - 1) / 2) * width
            bp = ax.boxplot([rng[labels == r] for r in names], positions=pos, widths=width * 0.9, patch_artist=True,
                            showfliers=False)  # fmt: skip
            for box in bp["boxes"]:
                box.set_facecolor(f"C{k}")
            ax.plot([], [], color=f"C{k}", lw=6, label=name)
        ax.set_xticks(np.arange(len(names)), names)
        ax.set_ylabel(f"{CHANNELS[c]} range m/s²", fontsize=8)
    axes[0, 0].legend(fontsize=7, ncol=len(cols))
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path


def confusion_figure(path: Path, matrices: dict[str, Any], classes: Sequence[str]) -> Path:
    """One confusion matrix (rows true, columns predicted, real test windows) per classifier."""
    plt = _plt()
    fig, axes = plt.subplots(1, len(matrices), figsize=(3.2 * len(matrices), 3.2), squeeze=False)
    for ax, (name, m) in zip(axes[0], matrices.items(), strict=True):
        a = np.asarray(m)
        ax.imshow(a, cmap="Blues")
        for (i, j), v in np.ndenumerate(a):
            ax.text(j, i, str(v), ha="center", va="center", fontsize=7)
        ax.set_xticks(range(len(classes)), classes, rotation=60, fontsize=7)
        ax.set_yticks(range(len(classes)), classes, fontsize=7)
        ax.set_title(f"trained on {name}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)
    return path
