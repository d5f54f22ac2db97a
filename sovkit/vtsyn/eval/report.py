"""Outputs of ``sov evaluate --out DIR``: results.json, table2.md, table3.md, the figures and report.md."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from sovkit.alignment.dataset import CHANNELS
from sovkit.vtsyn.eval import figures
from sovkit.vtsyn.eval.tables import interval_note, table_three_markdown, table_three_tstr_markdown, table_two_markdown

FIGURES = [f"windows_{c}.png" for c in CHANNELS] + ["spectra.png", "amplitude.png", "confusion.png"]


def write_outputs(out: Path, results: dict[str, Any], real: npt.NDArray[np.float32], roads: Sequence[str],
                  models: dict[str, npt.NDArray[np.float32]], *, figures: bool = True) -> list[Path]:  # fmt: skip
    """Write every file; returns their paths."""
    out.mkdir(parents=True, exist_ok=True)
    written = [out / "results.json", out / "table2.md", out / "table3.md", out / "table3_tstr.md"]
    (out / "results.json").write_text(json.dumps(results, indent=2))
    (out / "table2.md").write_text(table_two_markdown(results) + "\n")
    (out / "table3.md").write_text(table_three_markdown(results) + "\n")
    (out / "table3_tstr.md").write_text(table_three_tstr_markdown(results) + "\n")
    pictures: list[str] = []
    if figures:
        pictures = draw(out, results, real, roads, models)
        written += [out / p for p in pictures]
    (out / "report.md").write_text(report_markdown(results, pictures))
    return [*written, out / "report.md"]


def draw(out: Path, results: dict[str, Any], real: npt.NDArray[np.float32], roads: Sequence[str],
         models: dict[str, npt.NDArray[np.float32]]) -> list[str]:  # fmt: skip
    for c in range(3):
        figures.windows_figure(out / FIGURES[c], real, models, roads, c)
    figures.spectra_figure(out / "spectra.png", real, models, roads)
    figures.amplitude_figure(out / "amplitude.png", real, models, roads)
    matrices = {"real": results["real_classifier"]["confusion"]}
    matrices.update({n: m["table3"]["confusion"] for n, m in results["models"].items() if m.get("table3")})
    figures.confusion_figure(out / "confusion.png", matrices, results["classes"])
    return list(FIGURES)


def report_markdown(results: dict[str, Any], pictures: Sequence[str]) -> str:
    r = results["real_classifier"]
    simple = results.get("simple") or []
    lines = [
        "# Evaluation report",
        "",
        (
            f"Dataset `{results['dataset']}`, split `{results['split']}`: {results['n_windows']} windows; "
            f"models: {', '.join(results['models']) or 'none'}"
            + (f" (simple baselines: {', '.join(simple)})" if simple else "")
            + f". {interval_note(results)}; percentile bootstrap of the units for RMSE, freq ssim and the "
            "classification scores, half-sampling of the units for FID; the classifiers' training is not resampled."
        ),
        "",
        "## Table II: synthetic against real windows of the same images",
        "",
        (
            "RMSE in m/s² (pointwise, dominated by the random contact-patch phase) and in the paper's normalised "
            "units (each channel divided by the 99.5th percentile of |a| of the real train windows: the one to "
            "compare with the paper's values), FID on the penultimate features of the road-type CNN trained on "
            "real windows, freq ssim = cosine similarity of |rfft| (mean removed; 1 = same spectrum)."
        ),
        "",
        table_two_markdown(results),
        "",
        "## Table III: the paper's protocol (train on real, test on synthetic)",
        "",
        (
            'The paper: "we initially trained a CNN-based classification algorithm based on real tactile data. '
            'Subsequently, the tactile data synthesized by various algorithms were evaluated." The road-type CNN '
            "trained on the real train windows classifies each model's synthetic windows against their images' "
            "road types; the row `real` is the same CNN on the real windows (the ceiling). Weighted = "
            "support-weighted averages (recall then equals accuracy), macro beside them. "
            f"Chance {r['chance_rate']:.3f}, majority class {r['majority_rate']:.3f}."
        ),
        "",
        table_three_markdown(results),
        "",
        "## Table III, the other protocol: train on synthetic, test on real",
        "",
        "A CNN trained on each model's synthetic train windows classifies the real windows.",
        "",
        table_three_tstr_markdown(results),
        "",
    ]
    titles = {"spectra.png": "Mean magnitude spectra per road type", "amplitude.png": "Amplitude range per road type",
              "confusion.png": "Confusion matrices (real test windows)"}  # fmt: skip
    if pictures:
        lines += ["## Figures", ""]
        for p in pictures:
            lines += [f"### {titles.get(p, p.removesuffix('.png').replace('_', ' '))}", "", f"![{p}]({p})", ""]
    return "\n".join(lines)
