#!/usr/bin/env bash
# Interleaved d2r bench, ABBA: v4 model / v5 model (v4's field, S1's head at w = 1), same tree,
# venv and client, on the idle machine. runs/v4: the v4 checkpoint (MODEL_CARD's recipe, or the
# commit before Session 18's asset change); v5 is the embedded default.
set -eu
cd "$(dirname "$0")/../../.."
out=docs/bench/v5
mkdir -p $out
for run in v4-1 v5-1 v5-2 v4-2; do
  v=${run%-*}
  if [ $v = v4 ]; then m=runs/v4; else m=server/dream2reward/assets/default_model; fi
  HF_HUB_OFFLINE=1 .venv/bin/d2r bench --model $m --concurrency 32 --frames-per-stream 48 --ratio-pairs 3 \
    --out /tmp/bench-$run > /tmp/bench-$run.log 2>&1
  cp /tmp/bench-$run/bench.json $out/$run.json
  python3 -c "
import json;d=json.load(open('$out/$run.json'));r=d['ratios'];s=d['server']['32']
print('$run', d['model'], round(s['throughput_fps'],1), {k:round(v,3) for k,v in r.items()})"
done
