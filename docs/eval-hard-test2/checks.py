"""Sessions 19–20: a candidate's step-2 checks (R1: docs/eval-dev2/rewind-cost-rule.md; H686:
head-demos-rule.md) per draw, from each `d2r eval` report's metrics.json: forward vs reversed,
the hold ordering, median |log ρ|; and the offline-RL protocol's pooled AUC. Pooled AUCs on the
union: docs/eval-hard-test2/pool.py.
Usage: checks.py [CANDIDATE]   (default R1; from the repository root, reports under
reports/<set>-<CANDIDATE>)"""

import json
import sys
from pathlib import Path

candidate = sys.argv[1] if len(sys.argv) > 1 else "R1"

for name in ("hard-test", "hard-test2", "hard-test3"):
    for model in ("S1w1", candidate):
        m = json.loads(Path(f"reports/{name}-{model}/metrics.json").read_text())
        fwd = m["direction"]["Dream2Reward"]["auc"]
        hold = list(m["hold"].values())
        ordered = hold[0] > hold[1] > hold[2]
        lr = m["log_ratio"]["all"]["median_abs"]
        print(
            f"{name:10s} {'v5' if model == 'S1w1' else model:3s} fwd-vs-rev {fwd:.3f}  hold "
            + " / ".join(f"{h:+.3f}" for h in hold)
            + f" ({'ordered' if ordered else 'NOT ordered'})  median |log ρ| {lr:.3f}"
        )
for model in ("v5", candidate):
    m = json.loads(Path(f"reports/rl-offline-{model}/metrics.json").read_text())
    print(f"rl-offline {model}: pooled AUC {m['methods']['Dream2Reward']['auc']:.3f}")
