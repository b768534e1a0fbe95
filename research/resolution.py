"""What mw-dev2 can resolve: paired task-bootstrap intervals between two real `d2r eval` runs
of it (reports written before `streams.npz` kept episode ids: both runs list the dataset's
pooled episodes in its order, checked through the labels and stream lengths).
Usage: resolution.py DATASET V4_REPORT H1_REPORT"""

import sys

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.data.rollout_modes import POST_SUCCESS_MODES
from dream2reward.evaluation.breakdown import episode_meta
from dream2reward.evaluation.interval import auc_intervals, interval_tables


def rows(z, name: str, n: int) -> np.ndarray:
    return np.array([z[f"{name}/{k}"].mean() for k in range(n)])


def main() -> None:
    data, v4_dir, h1_dir = sys.argv[1:4]
    meta = [episode_meta(r) for r in Dataset(data)]
    meta = [m for m in meta if m["mode"] not in POST_SUCCESS_MODES]
    v4, h1 = np.load(f"{v4_dir}/streams.npz"), np.load(f"{h1_dir}/streams.npz")
    assert np.array_equal(v4["success"], h1["success"]) and len(v4["success"]) == len(meta)
    n = len(meta)
    for k in range(n):  # the same valid steps of the same episodes
        assert len(v4[f"Dream2Reward/{k}"]) == len(h1[f"Dream2Reward/{k}"])

    r_v4, p_v4 = rows(v4, "Dream2Reward", n), rows(v4, "progress head", n)
    means = {
        "v4 (r + 0.5 p)": r_v4,
        "v3 (r)": r_v4 - 0.5 * p_v4,  # the field's reward: the served row less the head's term
        "H1 head (r + 0.5 p_H1)": rows(h1, "Dream2Reward", n),
        "angle-only + 0.5 p": rows(v4, "angle-only + w·progress", n),
    }
    subsets = {"pooled": np.arange(n)}
    subsets |= {p: np.flatnonzero([m["protocol"] == p for m in meta]) for p in ("short", "fixed")}
    contrasts = [("v4 (r + 0.5 p)", m) for m in means if not m.startswith("v4")]
    iv = auc_intervals(means, v4["success"], [m["task"] for m in meta], subsets, contrasts)
    print("\n".join(interval_tables(iv)))  # the report's own tables


if __name__ == "__main__":
    main()
