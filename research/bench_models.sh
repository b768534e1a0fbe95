#!/bin/bash
# issue 43: two checkpoints through `d2r bench` alternately in one run (the machine's drift
# hits both alike; read the ratios): server and in-process frames/s at 32 streams, one
# camera-paced stream's p50 against a paced encoder pass.
# Usage: research/bench_models.sh MODEL_A MODEL_B OUT [ROUNDS]  ("default": the embedded model)
set -eu
abs() { [ "$1" = default ] && echo default || realpath -m "$1"; }   # before the cd below
A=$(abs "$1") B=$(abs "$2") OUT=$(realpath -m "$3") ROUNDS=${4:-2}
cd "$(git rev-parse --show-toplevel)" && source .venv/bin/activate
export HF_HUB_OFFLINE=1
mkdir -p "$OUT"
for round in $(seq "$ROUNDS"); do
  for who in "a $A" "b $B"; do
    set -- $who
    echo "== round $round: $1 = $2"
    model=(); [ "$2" = default ] || model=(--model "$2")
    d2r bench --quick "${model[@]}" --concurrency 32 --compare-at 32 --ratio-pairs 3 \
      --out "$OUT/$1-$round"
  done
done
