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
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from sovkit.errors import LogExistsError
from sovkit.extras import NEEDS, require
from sovkit.timebase import now_ns

if TYPE_CHECKING:
    from sovkit.acquisition.recorder import Recorder
    from sovkit.sim.fakes.rig import FakeRig


def run(args: argparse.Namespace) -> int:
    """Record, simulate, align; print what each step produced."""
    # every package the chosen steps import, checked before step 1 (not minutes into step 5)
    steps = NEEDS["sim"] + NEEDS["dataset"] + (() if args.no_train else NEEDS["train"])
    require("sov demo" + (" --no-train" if args.no_train else ""), "demo", dict.fromkeys(steps))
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
        # label the drive as an operator does (the start label, then keys 1-6 and d/n at each road change)
        changes = fake.label_changes(now_ns() + round((args.record_seconds + 5.0) * 1e9))
        _, road, lighting = changes[0]
        rig = replace(rig, labels=replace(rig.labels, road_type=road, lighting=lighting))  # type: ignore[arg-type]
        recorder = Recorder(rig, recorded, rig_text=text)
        labeller = threading.Thread(target=_label, args=(recorder, fake, changes[1:]), daemon=True)
        labeller.start()
        recorder.run(args.record_seconds)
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
    if not args.no_train:
        from sovkit.vtsyn.demo import evaluate_demo, train_demo  # torch is imported only in sovkit.vtsyn

        train_demo(out)
        if not args.no_eval:
            evaluate_demo(out)
    print(f"\nnext: sov info {simulated}   sov dataset plot {out / 'dataset'} --out {out / 'plots'}")
    return 0


def _label(recorder: Recorder, fake: FakeRig, changes: list[tuple[int, str, str]]) -> None:
    """Set the recorder's road type and lighting when the fake vehicle enters each route segment."""
    for at_ns, road, lighting in changes:
        time.sleep(max(0.0, (at_ns - now_ns()) / 1e9))
        if fake.stop_event.is_set():
            return
        recorder.set_label(road_type=road, lighting=lighting)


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
