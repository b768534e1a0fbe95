"""A candidate's step-2 checks per test draw, from each `d2r eval` report's metrics.json:
forward vs reversed, the hold ordering, median |log ρ|; and the offline-RL protocol's pooled
AUC. Pooled AUCs on the union of the draws: pool.py beside this file. Used for R1 and H686
(Sessions 19–20, with BASELINE S1w1 for the draws and v5 for rl-offline) and later candidates.
Usage: checks.py CANDIDATE BASELINE [RL_BASELINE]   (from the repository root; reads
reports/<set>-<NAME>/metrics.json for the three draws and reports/rl-offline-<NAME>; RL_BASELINE
defaults to BASELINE)"""

import json
import sys
from pathlib import Path


def metrics(report: str) -> dict:
    return json.loads(Path(f"reports/{report}/metrics.json").read_text())


def main() -> None:
    candidate, baseline = sys.argv[1], sys.argv[2]
    rl_baseline = sys.argv[3] if len(sys.argv) > 3 else baseline
    for name in ("hard-test", "hard-test2", "hard-test3"):
        for model in (baseline, candidate):
            m = metrics(f"{name}-{model}")
            fwd = m["direction"]["Dream2Reward"]["auc"]
            hold = list(m["hold"].values())
            ordered = hold[0] > hold[1] > hold[2]
            lr = m["log_ratio"]["all"]["median_abs"]
            print(
                f"{name:10s} {model:4s} fwd-vs-rev {fwd:.3f}  hold "
                + " / ".join(f"{h:+.3f}" for h in hold)
                + f" ({'ordered' if ordered else 'NOT ordered'})  median |log ρ| {lr:.3f}"
            )
    for model in (rl_baseline, candidate):
        auc = metrics(f"rl-offline-{model}")["methods"]["Dream2Reward"]["auc"]
        print(f"rl-offline {model}: pooled AUC {auc:.3f}")


if __name__ == "__main__":
    main()
