"""Session 18's second step (weights-rule.md): S1's weight w* chosen on mw-dev2, judged on
mw-dev3 against v4 as served. r = raw - 0.5·p from each S1 run's per-step streams (the
components it served), so r + w·p is exactly what S1 at weight w would serve.
Usage: weights.py DEV2_S1 DEV3_S1 DEV3_V4"""

import sys

import numpy as np

from dream2reward.evaluation.breakdown import auc
from dream2reward.evaluation.comparison import read_streams
from dream2reward.evaluation.interval import auc_intervals, interval_tables

WEIGHTS = (0.25, 0.5, 0.75, 1.0, 1.5, 2.0)
SERVED = 0.5


def products(report: str) -> tuple[dict, dict[float, np.ndarray]]:
    """The report's episodes and, per w, each episode's mean of r + w·p."""
    ep = read_streams(report, "Dream2Reward")
    with np.load(f"{report}/streams.npz") as z:
        raw = [z[f"Dream2Reward/{i}"] for i in range(len(ep["id"]))]
        p = [z[f"progress head/{i}"] for i in range(len(ep["id"]))]
    assert all(len(a) == len(b) for a, b in zip(raw, p, strict=True))
    out = {
        w: np.array([(a - SERVED * b + w * b).mean() for a, b in zip(raw, p, strict=True)])
        for w in WEIGHTS
    }
    assert np.abs(out[SERVED] - ep["means"]).max() < 1e-12  # the served row, recomputed
    return ep, out


def aucs(ep, x) -> dict:
    """Pooled and per-protocol AUC of episode means x (as `d2r eval`'s tables)."""
    out = {"pooled": auc(x, ep["success"])}
    for q in ("short", "fixed"):
        i = np.flatnonzero(np.array(ep["protocol"]) == q)
        out[q] = auc(x[i], ep["success"][i])
    return out


def main() -> None:
    dev2, dev3, dev3_v4 = sys.argv[1:4]
    ep2, prod2 = products(dev2)
    print("choice on mw-dev2: S1's r + w·p")
    best = None
    for w in WEIGHTS:
        a = aucs(ep2, prod2[w])
        print(
            f"  w = {w:<4g} pooled {a['pooled']:.3f}  short {a['short']:.3f}  "
            f"fixed {a['fixed']:.3f}"
        )
        if best is None or a["pooled"] > best[1]:
            best = (w, a["pooled"])
    w_star = best[0]
    print(f"w* = {w_star:g}")

    ep3, prod3 = products(dev3)
    v4 = read_streams(dev3_v4, "Dream2Reward")
    assert v4["id"] == ep3["id"] and np.array_equal(v4["success"], ep3["success"])
    n = len(ep3["id"])
    subsets = {"pooled": np.arange(n)}
    subsets |= {q: np.flatnonzero(np.array(ep3["protocol"]) == q) for q in ("short", "fixed")}
    name = f"S1 w={w_star:g}"
    iv = auc_intervals(
        {name: prod3[w_star], "v4": v4["means"]},
        ep3["success"],
        ep3["task"],
        subsets,
        [(name, "v4")],
    )
    failed, tasks = int((~ep3["success"]).sum()), len(set(ep3["task"]))
    print(f"\njudged on mw-dev3 ({n} episodes, {failed} failed, {tasks} tasks)")
    print("\n".join(interval_tables(iv)))
    d = iv["difference"]
    ok = d["pooled"][f"{name} − v4"]["low"] > 0 and all(
        d[q][f"{name} − v4"]["value"] >= -0.01 for q in ("short", "fixed")
    )
    print(f"\nrule met: {ok}")
    print("\nfor the record, mw-dev3 at every w (not used for the choice):")
    for w in WEIGHTS:
        a = aucs(ep3, prod3[w])
        print(
            f"  w = {w:<4g} pooled {a['pooled']:.3f}  short {a['short']:.3f}  "
            f"fixed {a['fixed']:.3f}"
        )


if __name__ == "__main__":
    main()
