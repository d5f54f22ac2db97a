"""Steps 4-5 of ``sov demo``: train the tiny vtSyn model, sample it, train the baselines, evaluate.

Kept here, not in the command module, so torch is imported only inside ``sovkit.vtsyn``.
"""

from __future__ import annotations

import json
from pathlib import Path

from sovkit.vtsyn.runtime import speed_tensor

MIN_EVAL_PAIRS = 8  # train and test pairs the demo's evaluation needs


def train_demo(out: Path) -> None:
    """Step 4: train tiny (epochs cut for the demo) and sample the test split; print a short report.

    ``sov demo`` has checked the ``demo`` extra's packages before step 1."""
    import numpy as np
    import yaml

    from sovkit.alignment.dataset import PairedDataset
    from sovkit.vtsyn.sampling.samples import plot_samples, write_samples
    from sovkit.vtsyn.sampling.synthesizer import Synthesizer
    from sovkit.vtsyn.training.api import train
    from sovkit.vtsyn.training.config import packaged_config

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
    windows = syn.generate(feats, speed_tensor(rows))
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
