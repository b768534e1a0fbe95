"""Session 19 (rule.md): v5's served normalised reward against its raw reward, pooled across
tasks. normalised = (raw − μ_task) / σ_task with the shipped calibration.json, so an episode's
mean normalised reward is (mean raw − μ) / σ. v5's raw means come from S1 runs (recomputed at
w = 1 as all_dev.py does where the run served w = 0.5).
Usage: normalised.py dev | test   (from the repository root, reports under reports/)"""

import sys

import numpy as np

from dream2reward.evaluation.comparison import read_streams
from dream2reward.evaluation.interval import auc_intervals, interval_tables
from dream2reward.model.calibration import Calibration

CAL = "server/dream2reward/assets/default_model/calibration.json"
SETS = {
    "dev": [("dev2-S1", 0.5), ("dev3-S1", 0.5), ("dev2b-S1", 1.0), ("dev3b-S1", 1.0)],
    "test": [("hard-test-S1w1", 1.0), ("hard-test2-S1w1", 1.0), ("hard-test3-S1w1", 1.0)],
}


def v5(report: str, served: float) -> dict:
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


def main() -> None:
    which = sys.argv[1]
    ep = union([v5(f"reports/{r}", w) for r, w in SETS[which]])
    cal = Calibration.load(CAL).stats
    mu = np.array([cal[t][0] for t in ep["task"]])
    sigma = np.array([cal[t][1] for t in ep["task"]])
    means = {
        "normalised": (ep["means"] - mu) / sigma,
        "raw": ep["means"],
        "centred (not eligible)": ep["means"] - mu,
    }
    subsets = {"pooled": np.arange(len(ep["id"]))}
    subsets |= {q: np.flatnonzero(np.array(ep["protocol"]) == q) for q in ("short", "fixed")}
    pairs = [("normalised", "raw"), ("centred (not eligible)", "raw")]
    print(
        f"{which}: {len(ep['id'])} episodes ({int((~ep['success']).sum())} failed), "
        f"{len(set(ep['task']))} tasks; v5 as served, shipped calibration"
    )
    print(
        "\n".join(interval_tables(auc_intervals(means, ep["success"], ep["task"], subsets, pairs)))
    )
    print("\npooled normalised − raw, lower bound by bootstrap seed:")
    for seed in range(6):
        d = auc_intervals(means, ep["success"], ep["task"], subsets, pairs[:1], seed=seed)
        d = d["difference"]["pooled"]["normalised − raw"]
        print(f"  seed {seed}: {d['value']:+.4f} [{d['low']:+.5f}, {d['high']:+.4f}]")


if __name__ == "__main__":
    main()
