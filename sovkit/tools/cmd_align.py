"""``sov align LOGS... --out DATASET [--workers N | --scheduler tcp://HOST:8786 | local:N]``."""

from __future__ import annotations

import argparse
import sys
from importlib import resources
from pathlib import Path

import yaml
from tqdm import tqdm

from sovkit.alignment.dataset import SplitParams
from sovkit.alignment.labels import load_labels
from sovkit.alignment.windows import WindowParams
from sovkit.configtools import build
from sovkit.errors import ConfigError


def load_params(path: str | None, overrides: dict[str, object]) -> tuple[WindowParams, SplitParams]:
    """Alignment and split parameters from an optional YAML file plus command-line overrides."""
    data: dict[str, object] = {}
    packaged = Path(str(resources.files("sovkit.alignment") / "configs" / f"{path}.yaml")) if path else None
    if packaged is not None and packaged.is_file() and not Path(path or "").exists():
        path = str(packaged)  # a packaged alignment config by name (paper-exact)
    if path:
        try:
            data = yaml.safe_load(Path(path).read_text()) or {}
        except (OSError, yaml.YAMLError) as exc:
            raise ConfigError(f"{path}: cannot read alignment config ({exc})") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping with 'window' and 'split' sections")
    unknown = set(data) - {"window", "split"}
    if unknown:
        raise ConfigError(f"{path}: {sorted(unknown)[0]}: unknown key; allowed: window, split")
    window = {**(data.get("window") or {}), **{k: v for k, v in overrides.items() if v is not None}}  # type: ignore[dict-item]
    return build(WindowParams, window, "window"), build(SplitParams, data.get("split") or {}, "split")


def run(args: argparse.Namespace) -> int:
    """Align logs into a dataset with a progress bar."""
    params, splits = load_params(
        args.config,
        {
            "length": args.length,
            "keyframe_every_m": args.keyframe_every,
            "d_near": args.d_near,
            "d_far": args.d_far,
            "fix": args.fix,
            "odometry": args.odometry,
            "channels": args.channels,
        },
    )
    from sovkit.alignment.runner import align_logs  # here: scipy and the pipeline load only for `sov align`

    bar = tqdm(total=len(args.logs), unit="log", desc="align", disable=args.quiet or not sys.stderr.isatty())
    labels = load_labels(args.labels) if args.labels else None
    summary = align_logs(
        args.logs,
        args.out,
        params,
        splits,
        workers=args.workers,
        scheduler=args.scheduler,
        progress=lambda _: bar.update(),
        labels=labels,
    )
    bar.close()
    if not args.quiet:
        print(
            f"{args.out}: {summary['pairs']} pairs ({summary['added_pairs']} new from {len(summary['aligned'])} logs, "
            f"{len(summary['skipped'])} unchanged logs skipped)"
        )
        for name, err in summary["failed"].items():
            print(f"failed: {name}: {err}", file=sys.stderr)
    return 1 if summary["failed"] else 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "align",
        help="turn logs into a paired visual-tactile dataset",
        description="For each keyframe, cut the tactile samples of the road segment the camera saw "
        "(d_near..d_far ahead, default 0.6-20 m) using s(t) (RTK speed integration fused with the wheel's "
        "turning read from the tire signal, with a per-log fallback to RTK) and the rig's lever arms, "
        "resample them onto a uniform distance grid and add image + window to DATASET. Logs already "
        "in the dataset with the same content and parameters are skipped.",
    )
    p.add_argument("logs", nargs="+", metavar="LOG.mcap")
    p.add_argument("--out", "-o", required=True, help="dataset directory (created or extended)")
    p.add_argument("--workers", "-j", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument(
        "--scheduler",
        help="run one task per log on a Dask cluster: tcp://HOST:8786 (logs and --out on storage the workers "
        "share at the same paths) or local:N (a local cluster of N worker processes); needs the 'cluster' extra",
    )
    p.add_argument("--config", help="YAML with 'window' (alignment) and 'split' sections, or a packaged one by name: "
                   "paper-exact (the paper's: reference at the wheel, RTK odometry, every frame)")  # fmt: skip
    p.add_argument("--length", type=int, help="points per window (default 1024)")
    p.add_argument("--keyframe-every", type=float, help="metres between keyframes; 0 = every frame (default 2)")
    p.add_argument("--d-near", type=float, help="visible range start, m (default 0.6)")
    p.add_argument("--d-far", type=float, help="visible range end, m (default 20)")
    p.add_argument(
        "--fix", choices=["rtk-fixed", "rtk-float", "any"], help="least GNSS fix accepted (default rtk-fixed)"
    )
    p.add_argument(
        "--odometry",
        choices=["rtk", "wheel", "fused"],
        help="s(t) from RTK speed, the wheel, or both (default fused; falls back to RTK per log, reason in manifest)",
    )
    p.add_argument(
        "--channels",
        choices=["raw", "road", "both"],
        help="raw tactile (default), road = minus the wheel-synchronous average, both (road.npy beside tactile.npy)",
    )
    p.add_argument("--labels", help="CSV/YAML of road type and lighting by time (replaces the logs' /sov/labels)")
    p.add_argument("--quiet", "-q", action="store_true")
    p.set_defaults(func=run)
