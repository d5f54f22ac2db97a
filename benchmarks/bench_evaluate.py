"""Evaluation throughput and the wall time of a whole Table II/III run at tiny size.

    PYTHONPATH=. python3 benchmarks/bench_evaluate.py [--skip-run] [--threads 1]

1. Scoring per 1,000 windows (L = 256 and 1,024): RMSE + freq ssim + FID + downstream scores with
   200 bootstrap resamples, per road type and all roads (4 roads), plus the tiny classifier's
   feature pass. Synthetic random windows: the cost does not depend on their content.
2. The whole chain at the packaged tiny configs on a simulated 4-road drive (tests/eval_data.py):
   dataset, vtSyn (all stages), classifier, CGAN/CVAE/DiffWave (sharing vtSyn's condition encoder),
   then ``evaluate_runs`` with figures.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def scoring(length: int, n: int = 1000, resamples: int = 200) -> dict[str, float]:
    import torch

    from sovkit.vtsyn.baselines.config import load_models_config
    from sovkit.vtsyn.eval.classifier import RoadCNN, apply
    from sovkit.vtsyn.eval.compute import table_three, table_two

    rng = np.random.default_rng(0)
    real = rng.normal(size=(n, 3, length)).astype(np.float32)
    syn = rng.normal(size=(n, 3, length)).astype(np.float32)
    roads = [("asphalt", "gravel", "muddy", "brick")[i % 4] for i in range(n)]
    cfg, _ = load_models_config("tiny")
    model = RoadCNN(cfg.classifier, 4)
    table_two(real[:8], syn[:8], real[:8, 0, :4], syn[:8, 0, :4], roads[:8], resamples=0)  # warm-up: imports
    t = time.perf_counter()
    with torch.no_grad():
        pred, f_real = apply(model, real)
        _, f_syn = apply(model, syn)
    t_feat = time.perf_counter() - t
    t = time.perf_counter()
    table_two(real, syn, f_real, f_syn, roads, resamples=0)
    t_plain = time.perf_counter() - t
    t = time.perf_counter()
    table_two(real, syn, f_real, f_syn, roads, resamples=resamples)
    y = np.asarray([i % 4 for i in range(n)], np.int64)
    table_three(y, pred, ["a", "b", "c", "d"], resamples=resamples)
    t_boot = time.perf_counter() - t
    k = 1000 / n
    return {"features_s": t_feat * k, "table2_no_bootstrap_s": t_plain * k, "tables_bootstrap_s": t_boot * k}


def whole_run(root: Path) -> dict[str, float]:
    from sovkit.tools.cli import main
    from sovkit.vtsyn.eval import evaluate_runs
    from tests.eval_data import make_eval_dataset

    times: dict[str, float] = {}
    t = time.perf_counter()
    ds = make_eval_dataset(root)
    times["dataset (simulate + align)"] = time.perf_counter() - t
    steps = [("vtsyn", ["train", "all", str(ds), "--config", "tiny", "--out", str(root / "vtsyn"), "-q"])]
    steps.append(("classifier", ["train", "classifier", str(ds), "--out", str(root / "clf"), "-q"]))
    for kind in ("cgan", "cvae", "diffwave"):
        steps.append((kind, ["train", kind, str(ds), "--out", str(root / kind), "--condition-from",
                             str(root / "vtsyn"), "-q"]))  # fmt: skip
    for name, argv in steps:
        t = time.perf_counter()
        if main(argv) != 0:
            raise SystemExit(f"{name} failed")
        times[f"train {name}"] = time.perf_counter() - t
    t = time.perf_counter()
    res = evaluate_runs([root / k for k in ("vtsyn", "cgan", "cvae", "diffwave")], ds, classifier=root / "clf",
                        out=root / "ev", quiet=True)  # fmt: skip
    times[f"evaluate ({res['n_windows']} test windows, 200 resamples, figures)"] = time.perf_counter() - t
    times["whole Table II/III run"] = sum(times.values())
    from sovkit.vtsyn.eval.tables import as_text

    print(as_text(res))
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-run", action="store_true", help="only the scoring throughput")
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    import torch

    torch.set_num_threads(args.threads)
    for length in (256, 1024):
        r = scoring(length)
        print(f"scoring per 1,000 windows, L={length}: classifier features {r['features_s']:.2f} s, "
              f"Table II without bootstrap {r['table2_no_bootstrap_s']:.2f} s, Tables II+III with 200 resamples "
              f"{r['tables_bootstrap_s']:.2f} s")  # fmt: skip
    if not args.skip_run:
        with tempfile.TemporaryDirectory() as tmp:
            for name, s in whole_run(Path(tmp)).items():
                print(f"{name}: {s:.1f} s")
    print(f"(torch {torch.__version__}, {args.threads} thread(s), {torch.get_num_threads()} in use)")


if __name__ == "__main__":
    main()
