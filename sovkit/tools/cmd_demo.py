"""``sov demo``: the whole job on the built-in simulated rig, no hardware.

1. hardware-in-the-loop: every fake device of the default scenario runs in real time behind
   a pseudo-terminal (tire MCU, RTK receiver) or as the fake camera, and ``sov record``'s
   recorder logs them with the real drivers;
2. ``sov simulate`` writes the whole default drive (six road types, day and night) as fast
   as the CPU allows, through the same protocol decoders;
3. ``sov align`` turns both logs into a paired visual-tactile dataset and prints Table I;
4. ``sov train all`` trains the ``tiny`` vtSyn model on it (fewer epochs: a demo, not a model)
   and ``sov sample`` writes synthetic windows for the dataset's test split;
5. ``sov train cgan|cvae|diffwave`` trains the paper's baselines (tiny, vtSyn's condition
   encoder) and ``sov evaluate`` scores all four on the test split: Tables II-III, figures
   and ``report.md`` in ``evaluation/``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sovkit.errors import LogExistsError

MIN_EVAL_PAIRS = 8  # train and test pairs the demo's evaluation needs


def run(args: argparse.Namespace) -> int:
    """Record, simulate, align; print what each step produced."""
    from dataclasses import replace

    from sovkit.acquisition.config import load_rig
    from sovkit.acquisition.recorder import Recorder
    from sovkit.alignment.dataset import PairedDataset, SplitParams
    from sovkit.alignment.report import format_stats, stats
    from sovkit.alignment.runner import align_logs
    from sovkit.alignment.windows import WindowParams
    from sovkit.sim.fakes.rig import FakeRig
    from sovkit.sim.scenario import load_scenario, packaged_scenario, scenario_yaml
    from sovkit.sim.simulate import Simulation
    from sovkit.tools.info import format_info, log_info

    out = Path(args.out)
    if out.exists() and any(out.iterdir()):
        raise LogExistsError(f"{out} exists already and is not empty, not overwriting.")
    out.mkdir(parents=True, exist_ok=True)
    recorded, simulated = out / "recorded.mcap", out / "simulated.mcap"

    scenario, _ = load_scenario(packaged_scenario())
    scenario = replace(scenario, camera=replace(scenario.camera, width=args.width, height=args.height))
    scenario_path = out / "scenario.yaml"
    scenario_path.write_text(scenario_yaml(scenario), encoding="utf-8")
    print(
        "[1/5] hardware-in-the-loop: fake tire + RTK receiver on ptys, fake camera; "
        f"recording {args.record_seconds:g} s",
        flush=True,
    )
    fake = FakeRig(scenario_path, out / "rig.yaml", link_dir=out / "links", lead_s=1.0)
    fake.start()
    try:
        rig, text = load_rig(out / "rig.yaml")
        Recorder(rig, recorded, rig_text=text).run(args.record_seconds)
    finally:
        fake.stop()
    print(format_info(log_info(recorded)), flush=True)

    print(f"\n[2/5] simulating the default drive ({args.width}x{args.height} camera) -> {simulated}", flush=True)
    result = Simulation(
        scenario,
        simulated,
        scenario_text=scenario_path.read_text(),
        scenario_path=str(scenario_path),
        duration=args.sim_seconds,
    ).run()
    print(
        f"      {result.drive_seconds:.0f} s of drive in {result.wall_seconds:.1f} s: "
        f"{result.tire_samples} tire samples, "
        f"{result.frames} frames, {result.epochs} GNSS epochs",
        flush=True,
    )

    print(f"\n[3/5] aligning both logs -> {out / 'dataset'}", flush=True)
    summary = align_logs(
        [recorded, simulated], out / "dataset", WindowParams(), SplitParams(by="segment", segment_m=50.0, test=0.2)
    )
    for name, err in summary["failed"].items():
        print(f"      {name}: {err}", file=sys.stderr)
    print(format_stats(stats(PairedDataset(out / "dataset"))))
    trained = not args.no_train and train_demo(out)
    if trained and not args.no_eval:
        evaluate_demo(out)
    print(f"\nnext: sov info {simulated}   sov dataset plot {out / 'dataset'} --out {out / 'plots'}")
    return 0


def train_demo(out: Path) -> bool:
    """Step 4: train tiny (epochs cut for the demo) and sample the test split; print a short report."""
    try:
        import torchvision  # noqa: F401
    except ImportError:
        print("\n[4/5] skipped: the vtSyn trainer needs torch (pip install -e '.[demo]')")
        return False
    import numpy as np
    import torch
    import yaml

    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.api import train
    from sovkit.vtsyn.config import packaged_config
    from sovkit.vtsyn.sample import Synthesizer
    from sovkit.vtsyn.samples import plot_samples, write_samples

    cfg = yaml.safe_load(packaged_config("tiny").read_text())
    cfg["name"] = "tiny-demo"
    for stage, epochs in (("vae", 3), ("condition", 1), ("diffusion", 12)):
        cfg[stage]["train"]["epochs"] = epochs
    (out / "vtsyn-tiny-demo.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    run = out / "vtsyn-run"
    print(f"\n[4/5] training vtSyn (tiny config, demo epochs) on the dataset -> {run}", flush=True)
    results = train("all", out / "dataset", str(out / "vtsyn-tiny-demo.yaml"), run, quiet=True)
    for stage, r in results.items():
        print(
            f"      {stage:9s} {r['steps']:4d} steps  loss {r['first_loss']:.4g} -> {r['last_loss']:.4g}  "
            f"{r['samples_per_s']:.0f} samples/s"
        )
    info = json.loads((run / "run.json").read_text())
    print(f"      condition weights: {info['condition_weights']}")
    ds = PairedDataset(out / "dataset", "test")
    if not len(ds):
        ds = PairedDataset(out / "dataset")
    rows = [ds.rows[j] for j in ds.indices[:16]]
    syn = Synthesizer.from_run(run)
    feats = syn.features([out / "dataset" / r["image"] for r in rows])
    windows = syn.generate(feats, torch.tensor([float(r["speed_mps"]) for r in rows]))
    samples = out / "samples"
    write_samples(
        samples,
        windows,
        rows,
        model="vtsyn:tiny-demo",
        sampler=syn.cfg.sample.sampler,
        steps=syn.cfg.sample.steps,
        guidance=syn.cfg.sample.guidance,
    )
    plot_samples(samples, windows, rows, np.asarray(ds.tactile[ds.indices[:16]]), 4)
    print(
        f"      {len(windows)} synthetic windows {windows.shape[1:]} -> {samples / 'samples.npy'} (+ samples.parquet, "
        f"plots/)\n      more: sov sample {run} --dataset {out / 'dataset'} --split test --out {out / 'samples'}"
    )
    return True


def evaluate_demo(out: Path) -> None:
    """Step 5: the paper's baselines (tiny) beside vtSyn, scored by one harness: Tables II-III, report.md."""
    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.baselines.train import train_model
    from sovkit.vtsyn.eval.evaluate import evaluate_runs
    from sovkit.vtsyn.eval.tables import as_text

    dataset, runs = out / "dataset", [out / "vtsyn-run"]
    n_test, n_train = len(PairedDataset(dataset, "test")), len(PairedDataset(dataset, "train"))
    if n_test < MIN_EVAL_PAIRS or n_train < MIN_EVAL_PAIRS:
        print(
            f"\n[5/5] skipped: the evaluation needs {MIN_EVAL_PAIRS}+ pairs in the train and test splits "
            f"(have {n_train} / {n_test}: 50 m road segments are split at random; a longer --sim-seconds gives more)"
        )
        return
    print("\n[5/5] baselines (CGAN, CVAE, DiffWave; tiny, vtSyn's condition encoder) and evaluation", flush=True)
    for kind in ("cgan", "cvae", "diffwave"):
        run = out / f"{kind}-run"
        train_model(kind, dataset, "tiny", run, condition_from=str(out / "vtsyn-run"), quiet=True)
        runs.append(run)
    results = evaluate_runs(runs, dataset, split="test", out=out / "evaluation", resamples=100, quiet=True)
    print(as_text(results))
    print(f"      report: {out / 'evaluation' / 'report.md'} (tables, figures; a demo-sized model, not a result)")


def add_parser(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register the command."""
    p = sub.add_parser(
        "demo",
        help="record the simulated rig, simulate a drive, align both into a dataset, train and evaluate vtSyn",
        description="The whole job with no hardware: record the default scenario's fake devices "
        "through real ptys, simulate the default drive, align both logs into a paired "
        "visual-tactile dataset (prints the log summary and Table I), train the tiny vtSyn model "
        "and the paper's baselines on it and score them (Tables II-III, evaluation/report.md).",
    )
    p.add_argument("--out", "-o", default="sov-demo", help="output directory (default sov-demo; must be new or empty)")
    p.add_argument(
        "--record-seconds", type=float, default=8.0, help="hardware-in-the-loop recording length (default 8)"
    )
    p.add_argument("--sim-seconds", type=float, help="simulated drive length (default: the whole default drive)")
    p.add_argument("--width", type=int, default=320, help="simulated camera width (default 320)")
    p.add_argument("--height", type=int, default=180, help="simulated camera height (default 180)")
    p.add_argument("--no-train", action="store_true", help="skip steps 4-5 (training and evaluating the models)")
    p.add_argument("--no-eval", action="store_true", help="skip step 5 (baselines and evaluation)")
    p.set_defaults(func=run)
