"""``sov evaluate RUN... DATASET [--split test] [--classifier CLF] [--out DIR] [--json]``: Tables II-III."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sovkit.errors import ConfigError, LogExistsError
from sovkit.extras import NEEDS
from sovkit.vtsyn.runtime import pick_device, require_torch, set_threads


def run_log(args: argparse.Namespace) -> int:
    """``--log LOG``: the online scores of a drive as Table II (no torch needed)."""
    from sovkit.vtsyn.eval.log_report import log_report, log_report_text

    if args.paths:
        raise ConfigError("--log LOG takes no RUN or DATASET")
    results = log_report(args.log, resamples=args.bootstrap, seed=args.seed)
    print(json.dumps(results, indent=2) if args.json else log_report_text(results))
    return 0


def run(args: argparse.Namespace) -> int:
    """Score every RUN on DATASET's split; print the tables (or JSON); write files into --out."""
    require_torch("sov evaluate", NEEDS["train"])

    from sovkit.vtsyn.eval.evaluate import evaluate_runs
    from sovkit.vtsyn.eval.tables import as_text

    if args.out and (Path(args.out) / "results.json").exists():
        raise LogExistsError(f"{args.out}/results.json exists already, not overwriting; give a new --out")
    set_threads(args.threads)
    device = pick_device(args.device)
    results = evaluate_runs(args.runs, args.dataset, split=args.split, out=args.out, classifier=args.classifier,
                            config=args.config, resamples=args.bootstrap, seed=args.seed, device=device,
                            figures=not args.no_figures, quiet=args.quiet, sampler=args.sampler, steps=args.steps,
                            eta=args.eta, simple=not args.no_simple, block_m=args.block_m)  # fmt: skip
    print(json.dumps(results, indent=2) if args.json else as_text(results))
    if args.out and not args.json:
        print(f"{args.out}: results.json, table2.md, table3.md, table3_tstr.md, report.md"
              + ("" if args.no_figures else ", figures"))  # fmt: skip
    return 0


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "evaluate",
        help="score generators (vtSyn, CGAN, CVAE, DiffWave runs or samples folders): the paper's Tables II-III",
        description="For each RUN (a `sov train` run directory or a samples folder), synthesise windows for "
        "DATASET's --split and train split, then report per road type and for all roads (Table II): RMSE (m/s² "
        "and the paper's normalised units), FID on the penultimate features of a road-type CNN trained on real "
        "windows, freq ssim (cosine similarity of |rfft|); and Table III by the paper's protocol (that CNN, "
        "trained on real windows, classifies each model's synthetic --split windows: accuracy/precision/recall/"
        "F1) and by the other one (a CNN trained on each model's synthetic train windows classifies the real "
        "ones: table3_tstr). Beside the RUNs: the simple baselines nearest-neighbour retrieval, per-road-type "
        "mean window and vtSyn with shuffled image conditions (--no-simple: without). Each figure has a 95% "
        "interval resampling the dataset's split units (road segments or drives; --block-m: stretches of "
        "road). --out gets results.json, table2.md, table3.md, table3_tstr.md, PNG figures, report.md, the "
        "samples and the classifiers' runs.",
    )
    p.add_argument(
        "paths", nargs="*", metavar="PATH", help="RUN [RUN ...] DATASET: runs or samples folders, then the dataset"
    )
    p.add_argument("--log", metavar="LOG", help="instead: the online scores (/vtsyn/score) of a drive recorded with "
                   "`sov record --predict` or written by `sov predict`, per road type like Table II")  # fmt: skip
    p.add_argument("--split", default="test", help="split to evaluate on (default test)")
    p.add_argument("--classifier", metavar="CLF", help="a `sov train classifier` run for FID features "
                   "(default: train one on the real train windows into --out)")  # fmt: skip
    p.add_argument("--config", "-c", default="tiny", help="tiny|small|paper|paper-exact|YAML")
    p.add_argument("--out", "-o", help="output directory (results.json, tables, figures, report.md)")
    p.add_argument("--json", action="store_true", help="print results as JSON instead of tables")
    p.add_argument("--bootstrap", type=int, default=200, metavar="N", help="bootstrap resamples (default 200; 0 = off)")
    p.add_argument("--seed", type=int, default=0, help="sampling and bootstrap seed")
    p.add_argument("--device", choices=["cpu", "cuda"], help="default: cuda when available")
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads (default 1)")
    p.add_argument("--no-figures", action="store_true", help="tables only")
    p.add_argument("--sampler", choices=["ddpm", "ddim"], help="vtSyn runs: sample with this instead of the run's "
                   "config (ddpm: ancestral, all T steps, the paper's Eq. 12)")  # fmt: skip
    p.add_argument("--steps", type=int, help="vtSyn runs: DDIM steps (default: the run's config)")
    p.add_argument("--eta", type=float, help="vtSyn runs: DDIM eta (0 deterministic, 1 stochastic)")
    p.add_argument("--no-simple", action="store_true", help="without the simple baselines (nearest-neighbour, "
                   "class-mean, vtsyn-shuffled)")  # fmt: skip
    p.add_argument("--block-m", type=float, metavar="M", help="resample stretches of M metres of each drive instead "
                   "of the dataset's split units (for a split with few drives)")  # fmt: skip
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    p.set_defaults(func=_split_paths)


def _split_paths(args: argparse.Namespace) -> int:
    if args.log:
        return run_log(args)
    if len(args.paths) < 2:
        raise ConfigError("give at least one RUN and then the DATASET")
    args.runs, args.dataset = args.paths[:-1], args.paths[-1]
    return run(args)
