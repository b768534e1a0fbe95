#!/bin/bash
# issue 42: 64 streams flat out, the code before the scheduler fix (94b8b23^) against today's,
# alternating, each server on the embedded default model
cd "$(git rev-parse --show-toplevel)" && source .venv/bin/activate && mkdir -p logs
git worktree add -f /tmp/old-42 94b8b23^ 2>/dev/null || true
export HF_HUB_OFFLINE=1
PYTHONPATH=/tmp/old-42/server:/tmp/old-42/client python -m dream2reward.cli.main serve --port 51001 --metrics-port 0 > logs/serve-old42.log 2>&1 &
OLD=$!
d2r serve --port 51002 --metrics-port 0 > logs/serve-new42.log 2>&1 &
NEW=$!
sleep 40
for round in 1 2; do
  for who in "before 51001" "after 51002"; do
    set -- $who
    echo "== round $round: $1"
    d2r bench --target localhost:$2 --concurrency 64 --frames-per-stream 64
  done
done
kill $OLD $NEW
echo done
