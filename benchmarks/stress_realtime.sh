#!/usr/bin/env bash
# Repeat the real-time tests (pytest -m realtime) N times and print the failures per test.
#
#   benchmarks/stress_realtime.sh [-n N] [--load] [-- PYTEST_ARGS...]
#
# --load runs one CPU-bound process beside the tests (a busy in-car computer). PYTEST_ARGS
# replace the default selection (-m realtime), e.g. `-- tests/test_record_pty.py -k 3200hz`.
# Tests that print `MARGIN ...` lines (measured value/bound) have them collected in
# $OUT/margins.txt and summarised at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
runs=30 load=0
while [ $# -gt 0 ]; do
    case "$1" in
        -n) runs="$2"; shift 2 ;;
        --load) load=1; shift ;;
        --) shift; break ;;
        *) echo "usage: $0 [-n N] [--load] [-- PYTEST_ARGS...]" >&2; exit 2 ;;
    esac
done
[ $# -gt 0 ] || set -- -m realtime
out="${OUT:-$(mktemp -d /tmp/stress_realtime.XXXXXX)}"
mkdir -p "$out"
busy=""
cleanup() { if [ -n "$busy" ]; then kill "$busy" 2>/dev/null || true; fi; }
trap cleanup EXIT
if [ "$load" = 1 ]; then
    python3 -c "while True: pass" &
    busy=$!
fi
export PYTHONPATH="$PWD${PYTHONPATH:+:$PYTHONPATH}"
for i in $(seq 1 "$runs"); do
    python3 -m pytest -q -s -rA -n 0 -p no:cacheprovider "$@" >"$out/run$i.log" 2>&1 || true
    grep -E '^(PASSED|FAILED|ERROR) ' "$out/run$i.log" | sed -E 's/ - .*//' >>"$out/outcomes.txt" || true
    grep -oE 'MARGIN .*' "$out/run$i.log" >>"$out/margins.txt" || true
    echo "run $i/$runs: $(grep -cE '^PASSED ' "$out/run$i.log" || true) passed, $(grep -cE '^(FAILED|ERROR) ' "$out/run$i.log" || true) failed"
done
echo
echo "load: $([ "$load" = 1 ] && echo 'one CPU-bound process beside' || echo none)  runs: $runs  loadavg: $(cut -d' ' -f1-3 /proc/loadavg)"
printf '%-100s %6s %6s\n' test runs failed
awk '{split($0, a, " "); t = a[2]; n[t]++; if (a[1] != "PASSED") f[t]++}
     END {for (t in n) printf "%-100s %6d %6d\n", t, n[t], f[t] + 0}' "$out/outcomes.txt" | sort
if [ -s "$out/margins.txt" ]; then
    echo
    echo "margins (measured/bound), worst over the runs:"
    python3 benchmarks/margins.py "$out/margins.txt"
fi
echo "logs: $out"
