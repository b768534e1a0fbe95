#!/usr/bin/env bash
# The online SAC grid: every task × seed × reward, each run resumed from its checkpoint, so the
# same command goes on where a stopped one left off. Seed by seed (every task of a seed before
# the next seed); per task and seed the d2r run and the two
# cheap ones (sparse, then shaped: nothing rendered) go side by side, the cheap ones at a lower
# priority (on 2 cores they would otherwise halve the d2r run's pace). The d2r runs need a
# `d2r serve` at $TARGET.
#
#   d2r serve &
#   bash examples/online_sac/grid.sh                       # the defaults below
#   TASKS="reach-v3" SEEDS="0" STEPS=20000 bash examples/online_sac/grid.sh
#   python examples/online_sac/report.py runs/sac           # the table and curves, at any time
set -u
TASKS=${TASKS:-"reach-v3 drawer-close-v3 button-press-topdown-v3"}
SEEDS=${SEEDS:-"0 1 2"}
STEPS=${STEPS:-100000}
OUT=${OUT:-runs/sac}
TARGET=${TARGET:-localhost:50051}
EXTRA=${EXTRA:-}  # more run.py flags for every run, e.g. "--chunk 3000"
here=$(dirname "$0")
mkdir -p "$OUT"
run() {  # reward task seed [flags]: one run, its log beside it; a failure is told, not fatal
  local reward=$1 task=$2 seed=$3
  shift 3
  local dir="$OUT/$task-$reward-$seed"
  mkdir -p "$dir"
  python "$here/run.py" --reward "$reward" --task "$task" --seed "$seed" --steps "$STEPS" \
    --out "$dir" $EXTRA "$@" >>"$dir/log.txt" 2>&1 || echo "grid: $dir failed (see $dir/log.txt)"
}
for seed in $SEEDS; do
  for task in $TASKS; do
    run d2r "$task" "$seed" --target "$TARGET" &
    {
      renice -n 10 -p "$BASHPID" >/dev/null
      run sparse "$task" "$seed"
      run shaped "$task" "$seed"
    } &
    wait
    echo "grid: $task seed $seed done"
  done
done
python "$here/report.py" "$OUT"
