#!/usr/bin/env bash
# Interleaved d2r bench: v2.2 model / v3 model, same tree, venv and client.
set -eu
cd /work/main
out=docs/bench/v3
mkdir -p $out
for i in 1 2; do
  for v in v2.2 v3; do
    if [ $v = v2.2 ]; then m=runs/v2.2-model; else m=runs/default-v3/model; fi
    HF_HUB_OFFLINE=1 .venv/bin/d2r bench --model $m --concurrency 32 --frames-per-stream 48 --ratio-pairs 3 \
      --out /tmp/bench-$v-$i > /tmp/bench-$v-$i.log 2>&1
    cp /tmp/bench-$v-$i/bench.json $out/$v-$i.json
    python3 -c "
import json;d=json.load(open('$out/$v-$i.json'));r=d['ratios'];s=d['server']['32']
print('$v-$i', d['model'], round(s['throughput_fps'],1), {k:round(v,3) for k,v in r.items()})"
  done
done
