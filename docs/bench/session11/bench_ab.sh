#!/usr/bin/env bash
# Interleaved `d2r bench`, before / after / before / after, same venv and client, the server code
# of BEFORE (a git worktree of the older commit) against this tree's. From the repository root:
#   git worktree add /tmp/old-1f43968 1f43968 && bash docs/bench/session11/bench_ab.sh /tmp/old-1f43968
set -u
old=$1
out=docs/bench/session11
for i in 1 2; do
  for v in before after; do
    if [ $v = before ]; then pp=$old/server; else pp=; fi
    PYTHONPATH=$pp HF_HUB_OFFLINE=1 .venv/bin/d2r bench --concurrency 32 --frames-per-stream 48 \
      --ratio-pairs 3 --out /tmp/bench-$v-$i > /tmp/bench-$v-$i.log 2>&1
    cp /tmp/bench-$v-$i/bench.json $out/$v-$i.json
  done
done
