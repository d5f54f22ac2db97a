"""The dataset card: ``DATASET/README.md`` with Table I, splits, rejections, parameters, sources, figures.

:func:`render_card` returns the card of the dataset's current generation as Markdown with a
YAML front matter (the form the Hugging Face Hub reads; its ``license`` is the curator's: a
value already in the README is kept). :func:`write_card` writes it atomically, and with
``figures=True`` first draws the pair grids of ``sov dataset plot`` into ``DATASET/card/``
(``figures.json`` there says which generation they show). ``sov align`` rewrites the card's
text after every commit (milliseconds) and keeps the figures, marked stale once the dataset
has changed; ``sov dataset card`` redraws them (about 1.5 s of CPU per PNG of four pairs).
"""

from __future__ import annotations

import json
import os
import shutil
from collections import Counter
from pathlib import Path
from typing import Any

import yaml

from sovkit.alignment.dataset import DatasetError, iter_sources
from sovkit.errors import ConfigError

CARD = "README.md"
FIGURES = "card"  # beside README.md: pairs-NN.png and figures.json
FIGURE_PAIRS = 8
DEFAULT_LICENSE = "unknown"  # left for the curator
PAPER_ROADS = ("muddy", "gravel", "asphalt", "brick", "dirt", "cement")  # Table I's order
LIGHT_ORDER = ("day", "night")


def generation(root: Path) -> str:
    """The current generation's name (``000007``), or '' for a dataset without generations."""
    link = root / "current"
    return Path(os.readlink(link)).name if link.is_symlink() else ""


def _counts(root: Path) -> dict[str, Any]:
    """Table I (road type x lighting), splits and the manifest of the current generation."""
    import pyarrow.parquet as pq

    gen = root / "current" if (root / "current").is_symlink() else root
    try:
        manifest = json.loads((gen / "manifest.json").read_text())
        table = pq.read_table(gen / "index.parquet", columns=["road_type", "lighting", "split"])
    except (OSError, ValueError) as exc:
        raise DatasetError(f"{root}: not a dataset ({exc})") from exc
    cells: Counter[tuple[str, str]] = Counter()  # counted by Arrow: 100k rows in milliseconds
    for g in table.group_by(["road_type", "lighting"]).aggregate([([], "count_all")]).to_pylist():
        cells[(g["road_type"] or "unknown", g["lighting"] or "unknown")] += g["count_all"]  # as table_one()
    splits = Counter(
        {g["split"]: g["count_all"] for g in table.group_by("split").aggregate([([], "count_all")]).to_pylist()}
    )
    return {"manifest": manifest, "cells": cells, "splits": splits}


def _road_name(road: str) -> str:
    return f"{road.capitalize()} Road" if road in PAPER_ROADS else road.capitalize()


def _ordered(keys: set[str], order: tuple[str, ...]) -> list[str]:
    return [k for k in order if k in keys] + sorted(keys - set(order))


def _cell(text: object) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def table_one(cells: Counter[tuple[str, str]]) -> list[str]:
    """Table I as the paper prints it: Road Type, Light Condition, Number of Data (road named once)."""
    lines = ["| Road Type | Light Condition | Number of Data |", "| :-- | :-- | --: |"]
    roads = _ordered({r for r, _ in cells}, PAPER_ROADS)
    for road in roads:
        lights = _ordered({lt for r, lt in cells if r == road}, LIGHT_ORDER)
        for i, light in enumerate(lights):
            lines.append(f"| {_road_name(road) if i == 0 else ''} | {light.capitalize()} | {cells[(road, light)]:,} |")
    lines.append(f"| **Total** | | **{sum(cells.values()):,}** |")
    return lines


def _license(root: Path) -> str:
    """The license in the README's front matter (the curator's), else the default."""
    try:
        text = (root / CARD).read_text(encoding="utf-8")
    except OSError:
        return DEFAULT_LICENSE
    if text.startswith("---\n") and "\n---\n" in text[4:]:
        try:
            front = yaml.safe_load(text[4 : text.index("\n---\n", 4)])
        except yaml.YAMLError:
            return DEFAULT_LICENSE
        if isinstance(front, dict) and front.get("license"):
            return str(front["license"])
    return DEFAULT_LICENSE


def _figures(root: Path, gen: str) -> list[str]:
    try:
        info = json.loads((root / FIGURES / "figures.json").read_text())
    except (OSError, ValueError):
        return ["No figures yet: `sov dataset card DATASET` draws them (`sov align` only refreshes this text)."]
    files = [f for f in info.get("files", []) if (root / FIGURES / f).is_file()]
    what = (
        f"{info.get('pairs', '?')} pairs drawn at random (seed {info.get('seed', 0)}) by `sov dataset card`: per pair "
        "the camera image, the three tactile axes over distance ahead of the camera and their spatial spectra."
    )
    lines = [what, ""]
    if info.get("generation") != gen:
        stale = (
            f"**Stale:** drawn from generation {info.get('generation')}, the dataset is now at generation {gen}; "
            "`sov dataset card DATASET` redraws them."
        )
        lines = [stale, "", *lines]
    return lines + [f"![pairs {i}]({FIGURES}/{f})" for i, f in enumerate(files)]


def render_card(dataset_dir: str | Path, front_matter: dict[str, Any] | None = None) -> str:
    """The dataset card (Markdown with YAML front matter) of the current generation of ``dataset_dir``.

    ``front_matter`` adds keys to the front matter (e.g. an exporter's ``configs``); ``license``
    is the one already in the README, else ``unknown``, for the curator to set.
    """
    root = Path(dataset_dir)
    c = _counts(root)
    m, cells, splits = c["manifest"], c["cells"], c["splits"]
    params: dict[str, Any] = dict(m.get("params", {}))
    sources = list(iter_sources(m))
    rejected: Counter[str] = Counter()
    keyframes = 0
    for _, src in sources:
        rejected.update(src.get("rejected", {}))
        keyframes += int(src.get("keyframes", 0))
    pairs = sum(cells.values())
    gen = generation(root)
    front = {
        "license": _license(root),
        "pretty_name": root.name,
        "tags": ["visual-tactile", "tactile", "road-surface", "sovkit"],
        **(front_matter or {}),
    }
    d_near, d_far = params.get("d_near", 0.6), params.get("d_far", 20.0)
    channels = ", ".join(m.get("channels", []))
    out = ["---", yaml.safe_dump(front, sort_keys=False).rstrip(), "---", "", f"# {root.name}", ""]
    logs = f"{len(sources)} log{'s' if len(sources) != 1 else ''}"
    intro = (
        f"A paired visual-tactile dataset made by `sov align` ({m.get('code_version', '?')}, format "
        f"{m.get('format', '?')}, schema {m.get('schema_version', '?')}, generation {gen or '-'}): "
        f"{pairs:,} pairs from {logs}. Each pair is a camera image (the JPEG as recorded) and the tactile window "
        f"the wheel felt crossing the road the camera saw {d_near}-{d_far} m ahead, resampled to "
        f"{m.get('length', params.get('length', '?'))} points over distance (axes {channels}; m/s²)."
    )
    road = "`road.npy` (the road residual), " if (root / "road.npy").exists() else ""
    files = (
        "Files: `index.parquet` (one row per pair: id, source log, t0, s0, speeds, road type, lighting, fix, image, "
        f"split), `images/`, `tactile.npy` (float32 [N, 3, L], memory-mappable), {road}`manifest.json` "
        "(parameters, sources with sha256, code version)."
    )
    out += [
        intro,
        "",
        files,
        "",
        "## Table I: pairs per road type and light condition",
        "",
        *table_one(cells),
        "",
        "## Splits",
        "",
    ]
    sp = m.get("split", {})
    by = sp.get("by", "drive")
    unit = "drive" if by == "drive" else f"{sp.get('segment_m', '?')} m road segment"
    out += [
        f"By {unit} (val {sp.get('val', '?')}, test {sp.get('test', '?')}, seed {sp.get('seed', 0)}): the split of "
        f"each {unit} is a hash of its log's sha256"
        + (" and the segment; a window over segments of different splits is `excluded`." if by != "drive" else ".")
        + " A log with the same bytes lands in the same split when aligned again.",
        "",
        "| split | pairs |",
        "| :-- | --: |",
        *[f"| {name} | {splits[name]:,} |" for name in _ordered(set(splits), ("train", "val", "test", "excluded"))],
        "",
        "## Rejected keyframes",
        "",
        f"{keyframes:,} keyframes, {pairs:,} of them pairs; the others were rejected for:",
        "",
        "| reason | keyframes |",
        "| :-- | --: |",
        *[f"| {reason} | {n:,} |" for reason, n in sorted(rejected.items(), key=lambda kv: (-kv[1], kv[0]))],
        "",
        "## Alignment parameters",
        "",
        "| parameter | value |",
        "| :-- | :-- |",
    ]
    for key, value in params.items():
        shown = f"{len(value)} rows (a labels file)" if key == "labels" and isinstance(value, list) else value
        text = shown if isinstance(shown, str) and shown else json.dumps(shown)
        out.append(f"| {key} | `{_cell(text)}` |")
    out += [
        "",
        "## Sources",
        "",
        "| log | sha256 | pairs | keyframes | odometry |",
        "| :-- | :-- | --: | --: | :-- |",
    ]
    for key, src in sources:
        odo = src.get("odometry", {})
        mode = odo.get("mode", "") + (f" ({odo['fallback']})" if odo.get("fallback") else "")
        out.append(
            f"| {_cell(src.get('path') or src.get('name', key))} | `{src.get('sha256', key)}` | "
            f"{int(src.get('pairs', 0)):,} | {int(src.get('keyframes', 0)):,} | {_cell(mode)} |"
        )
    out += ["", f"Code version: {m.get('code_version', '?')}.", "", "## Figures", "", *_figures(root, gen), ""]
    out += [
        "## License",
        "",
        f"`{front['license']}`: the curator sets it in the front matter above (kept when the card is refreshed).",
        "",
    ]
    return "\n".join(out)


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")  # two writers never share a temporary file
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def draw_figures(dataset_dir: str | Path, count: int = FIGURE_PAIRS, seed: int = 0) -> list[Path]:
    """The pair grids of ``sov dataset plot`` in ``DATASET/card/``, with ``figures.json`` (their generation)."""
    from sovkit.alignment.dataset import PairedDataset
    from sovkit.alignment.report import plot_pairs

    if count < 1:
        raise ConfigError(f"--count {count}: expected at least 1 pair to draw")
    root = Path(dataset_dir)
    gen = generation(root)
    ds = PairedDataset(root)
    folder, tmp = root / FIGURES, root / f".{FIGURES}.tmp-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        drawn = plot_pairs(ds, tmp, count, seed)
        folder.mkdir(exist_ok=True)
        for p in drawn:
            os.replace(p, folder / p.name)
        names = {p.name for p in drawn}
        for old in folder.glob("pairs-*.png"):
            if old.name not in names:
                old.unlink()
        info = {"generation": gen, "pairs": min(count, len(ds)), "seed": seed, "files": sorted(names)}
        _atomic_write(folder / "figures.json", json.dumps(info, indent=2).encode())
    except OSError as exc:
        raise DatasetError(f"{root}: cannot write the card's figures ({exc})") from exc
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return [folder / n for n in sorted(names)]


def write_card(dataset_dir: str | Path, *, figures: bool = False, count: int = FIGURE_PAIRS, seed: int = 0) -> Path:
    """Write ``DATASET/README.md`` (atomically); ``figures``: redraw the figures first."""
    root = Path(dataset_dir)
    if figures:
        draw_figures(root, count, seed)
    path = root / CARD
    try:
        _atomic_write(path, render_card(root).encode("utf-8"))
    except OSError as exc:
        raise DatasetError(f"{path}: cannot write the dataset card ({exc})") from exc
    return path
