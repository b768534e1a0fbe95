#!/usr/bin/env bash
# Interleaved d2r bench, AB then BA as time allows: v5 model / v6 model (v5 with H686's head),
# same tree, venv and client. runs/default-v5/model: the v5 checkpoint (MODEL_CARD's recipe, or
# the commit before Session 20's asset change); v6 is the embedded default.
set -eu
cd "$(dirname "$0")/../../.."
out=docs/bench/v6
for run in "$@"; do
  v=${run%-*}
  if [ $v = v5 ]; then m=runs/default-v5/model; else m=server/dream2reward/assets/default_model; fi
  HF_HUB_OFFLINE=1 .venv/bin/d2r bench --model $m --concurrency 32 --frames-per-stream 48 --ratio-pairs 3 \
    --out /tmp/bench-$run > /tmp/bench-$run.log 2>&1
  cp /tmp/bench-$run/bench.json $out/$run.json
  python3 -c "
import json;d=json.load(open('$out/$run.json'));r=d['ratios'];s=d['server']['32']
print('$run', d['model'], round(s['throughput_fps'],1), {k:round(v,3) for k,v in r.items()})"
done
