#!/usr/bin/env bash
# The trainer's one prepared GPU check (issue 31): every command that takes a device, on one GPU.
#
#   benchmarks/gpu_check.sh [OUT]             # DEVICE=cuda (default): needs torch with a CUDA device
#   DEVICE=cpu benchmarks/gpu_check.sh [OUT]  # dry run: CUDA hidden, tiny only, fewer epochs
#
# Steps (each timed): the environment; the CUDA tests (tests/test_vtsyn_cuda.py, @pytest.mark.cuda)
# and the CPU device tests; a simulated drive aligned at 256 (tiny) and 1024 points (paper); `sov
# train all` tiny; `sov train vae --stop-after` + `--resume` against the uninterrupted stage; the
# classifier and the CGAN/CVAE/DiffWave baselines; `sov sample`; `sov evaluate` of the four runs;
# `sov predict` over the drive; a short `paper` run (1 epoch per stage) sampled once (cuda only);
# benchmarks/bench_online.py (latency per keyframe, then `sov record --predict --device`).
# Every figure goes to OUT/figures.txt (one "name: value" per line); logs to OUT/logs/.
# Budget: under 10 minutes on one GPU (the simulated drive takes ~1 min of CPU).
set -euo pipefail

DEVICE=${DEVICE:-cuda}
ROOT=$(cd "$(dirname "$0")/.." && pwd)
OUT=$(mkdir -p "${1:-$ROOT/benchmarks/out/gpu_check}" && cd "${1:-$ROOT/benchmarks/out/gpu_check}" && pwd)
PY=${PYTHON:-python3}
export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
case "$DEVICE" in
  cuda) ;;
  cpu) export CUDA_VISIBLE_DEVICES="" ;;  # `device: auto` in the configs then picks the CPU
  *) echo "DEVICE=$DEVICE: allowed cuda, cpu" >&2; exit 2 ;;
esac
FIG="$OUT/figures.txt"
LOGS="$OUT/logs"
mkdir -p "$LOGS"
: > "$FIG"
cd "$ROOT"

sov() { "$PY" -m sovkit.tools.cli "$@"; }
fig() { echo "$1: $2" | tee -a "$FIG"; }
step() {  # step NAME CMD...: run CMD with its output in logs/NAME.log, time it, stop the check if it fails
  local name=$1 t0=$SECONDS
  shift
  echo "== $name" >&2
  if ! "$@" > "$LOGS/$name.log" 2>&1; then
    fig "$name" "FAILED after $((SECONDS - t0)) s (log: $LOGS/$name.log)"
    tail -20 "$LOGS/$name.log" >&2
    exit 1
  fi
  fig "$name.seconds" "$((SECONDS - t0))"
}
stages() {  # stages RUN: samples/s, seconds and losses of each stage from run.json
  "$PY" - "$1" <<'EOF' | tee -a "$FIG"
import json, sys
from pathlib import Path
run = Path(sys.argv[1])
info = json.loads((run / "run.json").read_text())
print(f"{run.name}.device: {info.get('device')}")
for name, s in info.get("stages", {}).items():
    loss = lambda x: "-" if x is None else f"{x:.4g}"
    print(f"{run.name}.{name}: {s['steps']} steps, {s['samples_per_s']} samples/s, {s['seconds']} s, "
          f"loss {loss(s['first_loss'])} -> {loss(s['last_loss'])}")
EOF
}

# 1. environment
"$PY" - "$DEVICE" <<'EOF' | tee -a "$FIG"
import platform, sys
import torch
print(f"device: {sys.argv[1]}")
print(f"torch: {torch.__version__} (CUDA build {torch.version.cuda})")
print(f"cpu: {platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores")
if torch.cuda.is_available():
    p = torch.cuda.get_device_properties(0)
    print(f"gpu: {p.name}, {p.total_memory / 2**30:.1f} GiB, {torch.cuda.device_count()} visible, "
          f"bf16 {torch.cuda.is_bf16_supported()}")
elif sys.argv[1] == "cuda":
    sys.exit("DEVICE=cuda but torch sees no CUDA device (DEVICE=cpu for the dry run)")
EOF

# 2. the CUDA tests (they skip only without a CUDA device) and the CPU device tests
step tests "$PY" -m pytest -q -n 0 -rs -p no:cacheprovider tests/test_vtsyn_cuda.py tests/test_vtsyn_device.py
fig tests.result "$(tail -1 "$LOGS/tests.log")"

# 3. a simulated drive (four roads at 8 m/s), aligned for tiny (256 points) and paper (1024); per road the
#    first 55 % train, a 20 m gap, the rest test (tests/eval_data.py resplit: every road in both splits)
"$PY" - "$OUT/drive.yaml" <<'EOF'  # tests/eval_data.py's four-road drive, with a 320x180 camera
import sys
from pathlib import Path
import yaml
from tests.eval_data import SCENARIO
scenario = yaml.safe_load(SCENARIO)
scenario["scenario"] = "gpu-check"
scenario["camera"].update(width=320, height=180)
Path(sys.argv[1]).write_text(yaml.safe_dump(scenario, sort_keys=False))
EOF
echo "split: {by: drive, val: 0.0, test: 0.0}" > "$OUT/align.yaml"
resplit() { "$PY" -c "import sys; from pathlib import Path; from tests.eval_data import resplit; resplit(Path(sys.argv[1]))" "$1"; }
rm -rf "$OUT/ds256" "$OUT/ds1024" "$OUT/runs" "$OUT/samples" "$OUT/eval" "$OUT/scored.mcap"
[ -f "$OUT/drive.mcap" ] || step simulate sov simulate "$OUT/drive.yaml" --out "$OUT/drive.mcap" -q
step align256 sov align "$OUT/drive.mcap" --out "$OUT/ds256" --length 256 --keyframe-every 1 --config "$OUT/align.yaml" -q
resplit "$OUT/ds256"
"$PY" - "$OUT/ds256" <<'EOF' | tee -a "$FIG"
import sys
from sovkit.alignment.dataset import PairedDataset
print("ds256.pairs: " + ", ".join(f"{s} {len(PairedDataset(sys.argv[1], s))}" for s in ("train", "test")))
EOF

# 4. configs: tiny as packaged on the GPU, fewer epochs on the CPU; paper with one epoch per stage
"$PY" - "$DEVICE" "$OUT" <<'EOF'
import sys
from importlib import resources
from pathlib import Path
import yaml
device, out = sys.argv[1], Path(sys.argv[2])
def shortened(pkg: str, name: str, epochs: dict[str, int], **top: object) -> None:
    data = yaml.safe_load(Path(str(resources.files(pkg) / "configs" / f"{name}.yaml")).read_text())
    for section, n in epochs.items():
        data[section]["train"]["epochs"] = n
    data.update(top)
    (out / f"{pkg.rsplit('.', 1)[-1]}-{name}.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
cpu = device == "cpu"
shortened("sovkit.vtsyn", "tiny", {"vae": 3, "condition": 1, "diffusion": 8} if cpu else {})
shortened("sovkit.vtsyn.baselines", "tiny", {"classifier": 3, "cgan": 3, "cvae": 3, "diffwave": 3} if cpu else {})
shortened("sovkit.vtsyn", "paper", {"vae": 1, "condition": 1, "diffusion": 1})
EOF
TINY="$OUT/vtsyn-tiny.yaml"
MODELS="$OUT/baselines-tiny.yaml"
R="$OUT/runs"

# 5. tiny: the whole chain, then --stop-after / --resume of the VAE against the uninterrupted stage
step train_tiny sov train all "$OUT/ds256" --config "$TINY" --out "$R/tiny" -q
stages "$R/tiny"
step train_vae_stop sov train vae "$OUT/ds256" --config "$TINY" --out "$R/resumed" --stop-after 5 -q
step train_vae_resume sov train vae "$OUT/ds256" --config "$TINY" --out "$R/resumed" --resume -q
"$PY" - "$R/tiny" "$R/resumed" <<'EOF' | tee -a "$FIG"
import json, sys
a, b = (json.load(open(f"{r}/run.json"))["stages"]["vae"] for r in sys.argv[1:])
ca, cb = a["param_checksums"][0], b["param_checksums"][0]
print(f"resume.vae: stopped at 5 and resumed to {b['steps']} steps; parameter sum {cb:.9g} vs uninterrupted "
      f"{ca:.9g} (relative difference {abs(ca - cb) / max(abs(ca), 1e-12):.2e}; 0 on the CPU, cuDNN may differ)")
EOF

# 6. the classifier and the baselines (the vtSyn run's condition encoder)
step train_classifier sov train classifier "$OUT/ds256" --config "$MODELS" --out "$R/clf" -q
for kind in cgan cvae diffwave; do
  step "train_$kind" sov train "$kind" "$OUT/ds256" --config "$MODELS" --out "$R/$kind" --condition-from "$R/tiny" -q
done
for run in clf cgan cvae diffwave; do stages "$R/$run"; done

# 7. sample, evaluate, predict (the dry run on the CPU: DDIM 5 steps instead of the run's 50)
if [ "$DEVICE" = cuda ]; then FEW=(); else FEW=(--steps 5); fi
step sample sov sample "$R/tiny" --dataset "$OUT/ds256" --split test --out "$OUT/samples" --device "$DEVICE" \
  "${FEW[@]}"
fig sample.result "$(grep -E '^freq similarity|windows' "$LOGS/sample.log" | tr '\n' ' ')"
step evaluate sov evaluate "$R/tiny" "$R/cgan" "$R/cvae" "$R/diffwave" "$OUT/ds256" --split test \
  --classifier "$R/clf" --config "$MODELS" --out "$OUT/eval" --bootstrap 20 --no-figures --device "$DEVICE" "${FEW[@]}" -q
"$PY" - "$OUT/eval/results.json" <<'EOF' | tee -a "$FIG"
import json, sys
r = json.load(open(sys.argv[1]))
g = lambda e: "n/a" if e["value"] is None else f"{e['value']:.4g}"
print(f"evaluate.seconds_inside: {r['seconds']}, {r['n_windows']} test windows")
print(f"evaluate.real_windows: table3 accuracy {g(r['real_classifier']['accuracy'])} "
      f"(majority rate {r['real_classifier']['majority_rate']:.3f})")
for name, m in r["models"].items():
    t2, t3 = m["table2"]["all"], m["table3"]
    print(f"evaluate.{name}: rmse {g(t2['rmse'])} m/s², fid {g(t2['fid'])}, freq ssim {g(t2['freq_ssim'])}, "
          f"table3 accuracy {g(t3['accuracy'])}")
EOF
step predict sov predict "$OUT/drive.mcap" --run "$R/tiny" --classifier "$R/clf" --out "$OUT/scored.mcap" \
  --device "$DEVICE" "${FEW[@]}"
fig predict.result "$(tail -3 "$LOGS/predict.log" | tr '\n' ' ')"

# 8. a short paper run (full-size networks, 224x224 images, 1024-point windows): cuda only
if [ "$DEVICE" = cuda ]; then
  step align1024 sov align "$OUT/drive.mcap" --out "$OUT/ds1024" --length 1024 --keyframe-every 1 \
    --config "$OUT/align.yaml" -q
  resplit "$OUT/ds1024"
  step train_paper sov train all "$OUT/ds1024" --config "$OUT/vtsyn-paper.yaml" --out "$R/paper" -q
  stages "$R/paper"
  step sample_paper sov sample "$R/paper" --dataset "$OUT/ds1024" --split test --limit 32 --out "$OUT/samples-paper" \
    --device cuda
  fig sample_paper.result "$(grep -E 'windows' "$LOGS/sample_paper.log" | tr '\n' ' ')"
fi

# 9. the online benchmark: latency per keyframe (tiny and paper), then sov record --predict on this device
if [ "$DEVICE" = cuda ]; then ONLINE=(--reps 30 --record-s 20 --steps 10 50); else ONLINE=(--reps 5 --record-s 8 --steps 5); fi
step bench_online "$PY" benchmarks/bench_online.py --run "$R/tiny" --device "$DEVICE" "${ONLINE[@]}"
grep -vE '^#|^ *$' "$LOGS/bench_online.log" | sed 's/^/bench_online: /' | tee -a "$FIG"

fig total.seconds "$SECONDS"
echo "figures: $FIG" >&2
