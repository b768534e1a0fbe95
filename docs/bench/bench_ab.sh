#!/usr/bin/env bash
# Interleaved `d2r bench` runs of several models on the same tree, venv and client, one after
# another in the order given (ABBA: list them A, B, B, A). Each RUN is NAME=MODEL_DIR; NAME's
# bench.json is copied to OUT/NAME.json. From the repository root, on an idle machine:
#   docs/bench/bench_ab.sh docs/bench/v6 v6-2=server/dream2reward/assets/default_model v5-2=runs/default-v5/model
# BENCH_FLAGS replaces the d2r bench flags (they must include --concurrency 32), e.g. a shorter
# run: BENCH_FLAGS="--quick --concurrency 32 --compare-at 32" (about 4x shorter).
set -eu
flags=${BENCH_FLAGS:---concurrency 32 --frames-per-stream 48 --ratio-pairs 3}
cd "$(dirname "$0")/../.."
out=$1
shift
mkdir -p "$out"
for run in "$@"; do
  name=${run%%=*}
  model=${run#*=}
  # shellcheck disable=SC2086  # the flags are words
  HF_HUB_OFFLINE=1 .venv/bin/d2r bench --model "$model" $flags --out "/tmp/bench-$name" \
    > "/tmp/bench-$name.log" 2>&1
  cp "/tmp/bench-$name/bench.json" "$out/$name.json"
  .venv/bin/python -c "
import json, sys
d = json.load(open(sys.argv[1])); s = d['server']['32']
print(sys.argv[2], d['model'], round(s['throughput_fps'], 1), {k: round(v, 3) for k, v in d['ratios'].items()})
" "$out/$name.json" "$name"
done
