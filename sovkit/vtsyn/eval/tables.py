"""The paper's Table II (metric x model x road type) and Table III (model x acc/P/R/F1) as text and Markdown."""

from __future__ import annotations

from typing import Any

from sovkit.vtsyn.eval.compute import ALL, TABLE3_METRICS

LABELS = {"rmse": "RMSE (m/s²) ↓", "rmse_norm": "RMSE (normalised) ↓", "fid": "FID ↓", "freq_ssim": "freq ssim ↑"}
HEADER3 = ["accuracy", "precision", "recall", "F1", "precision (macro)", "recall (macro)", "F1 (macro)"]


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


def _three(rows: list[tuple[str, dict[str, Any] | None]], first: str) -> str:
    return _md([first, *HEADER3], [[name, *(cell(t.get(k)) for k in TABLE3_METRICS)] for name, t in rows if t])


def table_three_markdown(results: dict[str, Any]) -> str:
    """The paper's protocol: the CNN trained on real windows classifies each model's synthetic windows."""
    rows = [("real (ceiling)", results["real_classifier"])]
    rows += [(name, m.get("table3")) for name, m in results["models"].items()]
    return _three(rows, "windows classified")


def table_three_tstr_markdown(results: dict[str, Any]) -> str:
    """Train on synthetic, test on real: a CNN trained on each model's synthetic train windows."""
    rows = [("real (reference)", results["real_classifier"])]
    rows += [(name, m.get("table3_tstr")) for name, m in results["models"].items()]
    return _three(rows, "CNN trained on")


def interval_note(results: dict[str, Any]) -> str:
    iv = results.get("intervals") or {}
    return (f"95% intervals resampling {iv.get('units', '?')} {iv.get('unit', 'units')} "
            f"({results['resamples']} resamples)")  # fmt: skip


def as_text(results: dict[str, Any]) -> str:
    """The three tables for the terminal."""
    r = results["real_classifier"]
    chance = f"chance {r['chance_rate']:.3f}, majority class {r['majority_rate']:.3f}"
    return (
        f"Table II ({results['split']} split, {results['n_windows']} windows; {interval_note(results)})\n"
        + table_two_markdown(results)
        + "\n\nTable III, the paper's protocol (road-type CNN trained on real train windows, classifying each "
        + f"model's synthetic {results['split']} windows by their images' road types; weighted = "
        + f"support-weighted; {chance})\n"
        + table_three_markdown(results)
        + "\n\nTable III, train on synthetic / test on real (a CNN trained on each model's synthetic train "
        + f"windows, classifying the real {results['split']} windows)\n"
        + table_three_tstr_markdown(results)
        + "\n"
    )
