"""Session 18: what weights-rule.md promised to report, not to use. S1 at w = 1 against v4 on
all four dev sets (mw-dev2, mw-dev3 from runs served at 0.5, recomputed as r + 1·p; mw-dev2b,
mw-dev3b served at 1), and the third step's lower bound at bootstrap seeds 0-5.
Usage: all_dev.py (from the repository root, with the reports under reports/)"""

import numpy as np

from dream2reward.evaluation.comparison import read_streams
from dream2reward.evaluation.interval import auc_intervals, interval_tables


def s1_at_1(report: str, served: float) -> dict:
    ep = read_streams(report, "Dream2Reward")
    with np.load(f"{report}/streams.npz") as z:
        n = len(ep["id"])
        raw = [z[f"Dream2Reward/{i}"] for i in range(n)]
        p = [z[f"progress head/{i}"] for i in range(n)]
    ep["means"] = np.array([(a - served * b + b).mean() for a, b in zip(raw, p, strict=True)])
    return ep


def union(parts: list[dict]) -> dict:
    out = {k: [x for p in parts for x in p[k]] for k in ("id", "task", "protocol")}
    out["success"] = np.concatenate([p["success"] for p in parts])
    out["means"] = np.concatenate([p["means"] for p in parts])
    return out


def subsets(ep: dict) -> dict:
    out = {"pooled": np.arange(len(ep["id"]))}
    return out | {q: np.flatnonzero(np.array(ep["protocol"]) == q) for q in ("short", "fixed")}


def main() -> None:
    sets = [("dev2", 0.5), ("dev3", 0.5), ("dev2b", 1.0), ("dev3b", 1.0)]
    s1 = union([s1_at_1(f"reports/{d}-S1", w) for d, w in sets])
    v4 = union([read_streams(f"reports/{d}-v4", "Dream2Reward") for d, _ in sets])
    assert s1["id"] == v4["id"] and np.array_equal(s1["success"], v4["success"])
    means = {"S1 w=1": s1["means"], "v4": v4["means"]}
    iv = auc_intervals(means, v4["success"], v4["task"], subsets(v4), [("S1 w=1", "v4")])
    print(f"all four dev sets: {len(v4['id'])} episodes, {len(set(v4['task']))} tasks")
    print("\n".join(interval_tables(iv)))

    fresh = [
        read_streams(f"reports/{d}-{m}", "Dream2Reward")
        for m in ("S1", "v4")
        for d in ("dev2b", "dev3b")
    ]
    a, b = union(fresh[:2]), union(fresh[2:])
    print("\nthird step (mw-dev2b + mw-dev3b), pooled S1 w=1 - v4 lower bound by bootstrap seed:")
    for seed in range(6):
        d = auc_intervals(
            {"S1": a["means"], "v4": b["means"]},
            b["success"],
            b["task"],
            subsets(b),
            [("S1", "v4")],
            seed=seed,
        )["difference"]["pooled"]["S1 − v4"]
        print(f"  seed {seed}: {d['value']:+.4f} [{d['low']:+.5f}, {d['high']:+.4f}]")


if __name__ == "__main__":
    main()
