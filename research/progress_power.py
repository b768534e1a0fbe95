"""Session 21 (rule.md): r_t + p_t^k against v6's r_t + p_t, from v6's `d2r eval` per-step
streams (r = raw − p). Usage, from the repository root:
  power.py explore REPORT[,REPORT...]      k = 1, 2, 3, 4, 6, 8: pooled / short / fixed
  power.py judge K REPORT[,REPORT...]      one k against v6, with intervals and families"""

import sys

import numpy as np

from dream2reward.evaluation.interval import auc_intervals
from research.gate import judge, load, subsets  # v6's streams, as the gate read them

KS = (1, 2, 3, 4, 6, 8)


def means(d: dict, k: float) -> np.ndarray:
    return np.array([(r + p**k).mean() for r, p in zip(d["r"], d["p"], strict=True)])


def main() -> None:
    cmd, rest = sys.argv[1], sys.argv[2:]
    if cmd == "explore":
        d = load(rest[0].split(","))
        sub = subsets(d)
        print(f"{len(d['success'])} episodes, {len(set(d['task']))} tasks")
        rows = {f"k={k}": means(d, k) for k in KS}
        res = auc_intervals(rows, d["success"], d["task"], sub)["auc"]
        for name in rows:
            print(f"{name:5s} " + "  ".join(f"{s} {res[s][name]['value']:.4f}" for s in sub))
        best = max(rows, key=lambda n: res["pooled"][n]["value"])  # first of ties: smaller k
        gain = res["pooled"][best]["value"] - res["pooled"]["k=1"]["value"]
        print(f"chosen: {best} ({gain:+.4f} over v6; goes on only if > +0.002)")
        return
    k = float(rest[0])
    d = load(rest[1].split(","))
    name = f"r+p^{rest[0]}"
    judge(d, {name: means(d, k), "v6": means(d, 1)}, name, width=8)


if __name__ == "__main__":
    main()
