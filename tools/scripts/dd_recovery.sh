#!/usr/bin/env bash
# How well `poise tune dd` recovers the model gain from an excited simulated run, over
# seeds: Bessel t_s = 0.6 running, excitation σ_v = 0.5 V, target ITAE t_s = 1, T = 100,
# 300 and 1 000 transitions from 1 s on, for the two noise kinds at σ_n = 0.05°:
#   process:     the linear plant's process noise, design from the plant truth;
#   measurement: noise on a full-state measurement, design from what the controller saw.
# Prints the median, min and max MRE per T and kind.
#   tools/scripts/dd_recovery.sh [SEEDS] [POISE]   (default 10, target/release/poise)
set -euo pipefail
seeds=${1:-10}
poise=${2:-target/release/poise}
dir=$(mktemp -d)
trap 'rm -rf "$dir"' EXIT
run() { "$poise" experiment --lockstep --controller bessel --param ts=0.6 --scenario hold \
  --excite-v 0.5 --duration 12 "$@" >/dev/null; }
mre() { "$poise" --json tune dd --data "$1" --method place --poles itae:1 --window "$2" \
  "${@:3}" 2>/dev/null | python3 -c 'import json,sys; print(json.load(sys.stdin)["mre"])'; }
for s in $(seq 1 "$seeds"); do
  run --seed "$s" --process-noise-deg 0.05 --out "$dir/p$s.csv"
  run --seed "$s" --estimate ideal --noise-deg 0.05 --process-noise-deg 0 --out "$dir/m$s.csv"
  for t in 100 300 1000; do
    w=$(python3 -c "print(1 + ($t + 0.5) * 0.01)")
    echo "process $t $(mre "$dir/p$s.csv" "1:$w" --state true)"
    echo "measurement $t $(mre "$dir/m$s.csv" "1:$w" --prefilter motor)"
  done
done | python3 -c '
import sys, statistics as st
rows = [l.split() for l in sys.stdin]
for kind in ("process", "measurement"):
    for t in ("100", "300", "1000"):
        m = [float(r[2]) for r in rows if r[0] == kind and r[1] == t]
        print(f"{kind:>11} T = {t:>4}: median MRE {st.median(m):.4f} (min {min(m):.4f}, max {max(m):.4f}, {len(m)} seeds)")
'
