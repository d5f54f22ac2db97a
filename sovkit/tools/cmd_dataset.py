"""``sov dataset stats|plot|card|export DATASET``."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sovkit.alignment.card import FIGURE_PAIRS, write_card
from sovkit.alignment.dataset import PairedDataset
from sovkit.alignment.report import format_stats, plot_pairs, stats


def run_stats(args: argparse.Namespace) -> int:
    """Table I and rejections."""
    s = stats(PairedDataset(args.dataset, args.split))
    print(json.dumps(s, indent=2) if args.json else format_stats(s))
    return 0


def run_plot(args: argparse.Namespace) -> int:
    """A grid of pairs as PNG files."""
    paths = plot_pairs(PairedDataset(args.dataset, args.split), Path(args.out), args.count, args.seed)
    for p in paths:
        print(p)
    return 0


def run_card(args: argparse.Namespace) -> int:
    """Draw the figures and write the dataset card."""
    print(write_card(args.dataset, figures=not args.no_figures, count=args.count, seed=args.seed))
    return 0


def run_export(args: argparse.Namespace) -> int:
    """Shards (webdataset) or Parquet (hf) of every split, to a directory or an s3:// prefix."""
    from tqdm import tqdm

    from sovkit.extras import require

    require("sov dataset export", "export", NEEDS_EXPORT[args.format])
    total = len(PairedDataset(args.dataset))
    with tqdm(total=total, unit="pair", desc=f"export {args.format}", disable=args.quiet) as bar:
        if args.format == "webdataset":
            from sovkit.alignment.export_wds import export_webdataset

            index = export_webdataset(args.dataset, args.out, shard_mb=args.shard_mb, progress=bar.update)
            counts = {k: (v["pairs"], len(v["shards"])) for k, v in index["splits"].items()}
            summary = ", ".join(f"{k} {n} pairs in {s} shards" for k, (n, s) in counts.items())
        else:
            from sovkit.alignment.export_hf import export_hf

            summary = ", ".join(
                f"{k} {n} pairs" for k, n in export_hf(args.dataset, args.out, progress=bar.update).items()
            )
    print(f"{args.out}: {summary}")
    return 0


NEEDS_EXPORT = {"webdataset": ("pyarrow", "fsspec"), "hf": ("pyarrow", "fsspec", "datasets")}


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``sov dataset``."""
    p = sub.add_parser(
        "dataset",
        help="inspect or export a paired dataset",
        description="Statistics and plots of a paired dataset; export to webdataset shards or HF Parquet.",
    )
    cmds = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    s = cmds.add_parser(
        "stats",
        help="pairs per road type x lighting (Table I), splits, rejections",
        description="Print the paper's Table I (pairs per road type x lighting), the splits and "
        "why keyframes were rejected.",
    )
    s.add_argument("dataset")
    s.add_argument("--split", help="only this split (train, val, test)")
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(func=run_stats)
    pl = cmds.add_parser(
        "plot",
        help="PNG grids of pairs: image, tactile window over distance, spectrum",
        description="Draw random pairs: the camera image, the three tactile axes over distance and "
        "their spatial spectra, four pairs per PNG.",
    )
    pl.add_argument("dataset")
    pl.add_argument("--out", "-o", required=True, help="directory for the PNG files")
    pl.add_argument("--count", type=int, default=12, help="pairs to draw (default 12)")
    pl.add_argument("--split", help="only this split")
    pl.add_argument("--seed", type=int, default=0)
    pl.set_defaults(func=run_plot)
    c = cmds.add_parser(
        "card",
        help="write DATASET/README.md: Table I, splits, rejections, parameters, sources, figures",
        description="Write the dataset card DATASET/README.md (Markdown with a YAML front matter, as the Hugging "
        "Face Hub reads it): Table I, the splits, the rejected keyframes by reason, the alignment parameters, the "
        "source logs with sha256 and the code version, and the pair figures of `sov dataset plot`, drawn into "
        "DATASET/card/ and linked. `sov align` refreshes the text after every commit; this command also redraws "
        "the figures. The license in the front matter is the curator's and is kept.",
    )
    c.add_argument("dataset")
    c.add_argument("--count", type=int, default=FIGURE_PAIRS, help=f"pairs to draw (default {FIGURE_PAIRS})")
    c.add_argument("--seed", type=int, default=0, help="which pairs are drawn (default 0)")
    c.add_argument("--no-figures", action="store_true", help="only the text; keep the figures as they are")
    c.set_defaults(func=run_card)
    ex = cmds.add_parser(
        "export",
        help="webdataset tar shards or Hugging Face Parquet, to a directory or s3://bucket/prefix",
        description="Export every split of DATASET. 'webdataset': tar shards of about --shard-mb per split "
        "(<id>.jpg as recorded, <id>.tactile.npy float32 [3, L], <id>.road.npy with the road channel, "
        "<id>.json the index row) and shards.json (pairs, bytes, sha256 per shard), written last. "
        "'hf': Parquet files that datasets.load_dataset(OUT) loads (Image and Array2D features, one "
        "split per dataset split) and a dataset card. Both carry manifest.json. OUT may be an fsspec "
        "URL (s3://bucket/prefix; keys from AWS_ACCESS_KEY_ID/AWS_SECRET_ACCESS_KEY, a server of one's own "
        "from AWS_ENDPOINT_URL). "
        "sov train reads a webdataset export directly (docs/vtsyn.md).",
    )
    ex.add_argument("dataset", help="paired dataset directory (sov align)")
    ex.add_argument("--format", "-f", choices=("webdataset", "hf"), required=True, help="tar shards or HF Parquet")
    ex.add_argument(
        "--out", "-o", required=True, help="directory or s3://bucket/prefix (refused if it holds an export)"
    )
    ex.add_argument("--shard-mb", type=float, default=256.0, help="webdataset: target shard size in MB (default 256)")
    ex.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    ex.set_defaults(func=run_export)
