#!/usr/bin/env bash
# Interleaved d2r bench, ABBA: v3 model / v4 model (v3 + the progress head), same tree, venv and client.
set -eu
cd "$(dirname "$0")/../../.."
out=docs/bench/v4
mkdir -p $out
for run in v3-1 v4-1 v4-2 v3-2; do
  v=${run%-*}
  if [ $v = v3 ]; then m=runs/default-v3/model; else m=runs/default-v4/model; fi
  HF_HUB_OFFLINE=1 .venv/bin/d2r bench --model $m --concurrency 32 --frames-per-stream 48 --ratio-pairs 3 \
    --out /tmp/bench-$run > /tmp/bench-$run.log 2>&1
  cp /tmp/bench-$run/bench.json $out/$run.json
  python3 -c "
import json;d=json.load(open('$out/$run.json'));r=d['ratios'];s=d['server']['32']
print('$run', d['model'], round(s['throughput_fps'],1), {k:round(v,3) for k,v in r.items()})"
done
