"""The paper's Table II (metric x model x road type) and Table III (model x acc/P/R/F1) as text and Markdown."""

from __future__ import annotations

from typing import Any

from sovkit.vtsyn.eval.compute import ALL, TABLE3_METRICS

LABELS = {"rmse": "RMSE (m/s²) ↓", "fid": "FID ↓", "freq_ssim": "freq ssim ↑"}


def cell(e: dict[str, Any] | None) -> str:
    """'value [low, high]' (or '-' for a missing or NaN figure); 3 decimals below 100, 1 above."""
    if not e or e.get("value") is None:
        return "-"

    def f(x: float) -> str:
        return f"{x:.1f}" if abs(x) >= 100 else f"{x:.3f}"

    if e.get("low") is None:
        return f(e["value"])
    return f"{f(e['value'])} [{f(e['low'])}, {f(e['high'])}]"


def _md(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])


def table_two_markdown(results: dict[str, Any]) -> str:
    """Rows metric x model, columns road types then all roads."""
    models = results["models"]
    roads = [r for r in results["roads"] if r != ALL] + [ALL]
    rows = []
    for metric, label in LABELS.items():
        for name, m in models.items():
            rows.append([label, name, *(cell(m["table2"].get(r, {}).get(metric)) for r in roads)])
    return _md(["metric", "model", *roads], rows)


def table_three_markdown(results: dict[str, Any]) -> str:
    """Rows: the classifier trained on real windows (reference), then one per model's synthetic windows."""
    rows = []
    entries = [("real (reference)", results["real_classifier"])] + [
        (name, m["table3"]) for name, m in results["models"].items() if m.get("table3")
    ]
    for name, t in entries:
        rows.append([name, *(cell(t.get(k)) for k in TABLE3_METRICS)])
    header = [
        "trained on",
        "accuracy",
        "precision",
        "recall",
        "F1",
        "precision (macro)",
        "recall (macro)",
        "F1 (macro)",
    ]
    return _md(header, rows)


def as_text(results: dict[str, Any]) -> str:
    """Both tables for the terminal."""
    r = results["real_classifier"]
    return (
        f"Table II ({results['split']} split, {results['n_windows']} windows; 95% bootstrap intervals)\n"
        + table_two_markdown(results)
        + "\n\nTable III (road-type CNN trained on each model's synthetic train windows, tested on real "
        + f"{results['split']} windows; weighted = support-weighted; chance {r['chance_rate']:.3f}, "
        + f"majority class {r['majority_rate']:.3f})\n"
        + table_three_markdown(results)
        + "\n"
    )
