"""Session 19 (progress-gate-rule.md): candidate G, r_t + p_t · max(0, a_t), against v5's
r_t + p_t, from each run's per-step streams (r = raw − w_served · p; a_t the angle-only row).
Usage: progress_gate.py   (from the repository root, reports under reports/)"""

import json
from collections import Counter
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.evaluation.breakdown import auc, breakdown, episode_meta
from dream2reward.evaluation.interval import auc_intervals, interval_tables

DEV = [("dev2-S1", 0.5), ("dev3-S1", 0.5), ("dev2b-S1", 1.0), ("dev3b-S1", 1.0)]


def rows(report: str, served: float) -> dict:
    """Episode means of v5 and G, with the episodes' ids, tasks, protocols and labels."""
    with np.load(f"reports/{report}/streams.npz") as z:
        ep = {k: z[f"episode/{k}"].tolist() for k in ("id", "task", "protocol")}
        n = len(ep["id"])
        raw, a, p = (
            [z[f"{m}/{i}"] for i in range(n)]
            for m in ("Dream2Reward", "angle-only", "progress head")
        )
        success = z["success"].astype(bool)
    r = [x - served * q for x, q in zip(raw, p, strict=True)]
    v5 = np.array([(x + q).mean() for x, q in zip(r, p, strict=True)])
    g = np.array([(x + q * np.maximum(0, y)).mean() for x, q, y in zip(r, p, a, strict=True)])
    root = json.loads(Path(f"reports/{report}/metrics.json").read_text())["dataset"]
    recs = {x.id: x for x in Dataset(root)}
    meta = [episode_meta(recs[i]) for i in ep["id"]]
    return {**ep, "success": success, "v5": v5, "G": g, "meta": meta}


def main() -> None:
    parts = [rows(r, w) for r, w in DEV]
    ep = {k: [x for p in parts for x in p[k]] for k in ("id", "task", "protocol", "meta")}
    success = np.concatenate([p["success"] for p in parts])
    means = {k: np.concatenate([p[k] for p in parts]) for k in ("G", "v5")}
    subsets = {"pooled": np.arange(len(success))}
    subsets |= {q: np.flatnonzero(np.array(ep["protocol"]) == q) for q in ("short", "fixed")}
    print(f"four dev sets: {len(success)} episodes, {len(set(ep['task']))} tasks")
    iv = auc_intervals(means, success, ep["task"], subsets, [("G", "v5")])
    print("\n".join(interval_tables(iv)))
    print("\nG − v5 pooled, by bootstrap seed:")
    for seed in range(6):
        d = auc_intervals(means, success, ep["task"], subsets, [("G", "v5")], seed=seed)
        d = d["difference"]["pooled"]["G − v5"]
        print(f"  seed {seed}: {d['value']:+.4f} [{d['low']:+.5f}, {d['high']:+.4f}]")
    b = breakdown(means, success, ep["meta"])
    print(f"\n{'family':14s}      G     v5")
    for f, row in b["family"].items():
        print(f"{f:14s} {row['G']:6.3f} {row['v5']:6.3f}")

    rl = rows("rl-offline-v5", 1.0)  # reported, deciding nothing
    print(
        f"\ndata/rl-offline ({len(rl['id'])} episodes): G {auc(rl['G'], rl['success']):.3f}, "
        f"v5 {auc(rl['v5'], rl['success']):.3f}"
    )
    for t in sorted(set(rl["task"])):
        i = np.flatnonzero(np.array(rl["task"]) == t)
        g, v = (auc(rl[k][i], rl["success"][i]) for k in ("G", "v5"))
        print(f"  {t[:40]:40s} G {g:.3f} v5 {v:.3f}")
        for k in ("G", "v5"):
            top = i[np.argsort(-rl[k][i], kind="stable")[: round(0.25 * len(i))]]
            modes = Counter(rl["meta"][j]["mode"] for j in top)
            ok = int(rl["success"][top].sum())
            print(
                f"    top {len(top)} by episode-mean {k}: {ok} successful, "
                f"{dict(modes.most_common())}"
            )


if __name__ == "__main__":
    main()
