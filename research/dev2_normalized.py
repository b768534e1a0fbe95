"""Session 17's dev-set measurement (normalized-rule.md): episode-mean normalized reward,
(mean raw − μ_task) / σ_task with a checkpoint's calibration, against raw, on one eval's
streams, with paired task-bootstrap intervals.
Usage: normalized.py DATASET REPORT CALIBRATION_JSON"""

import sys

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.data.rollout_modes import POST_SUCCESS_MODES
from dream2reward.evaluation.breakdown import breakdown, episode_meta
from dream2reward.evaluation.interval import auc_intervals, interval_tables
from dream2reward.model.calibration import Calibration


def main() -> None:
    data, report, cal_path = sys.argv[1:4]
    meta = [episode_meta(r) for r in Dataset(data)]
    meta = [m for m in meta if m["mode"] not in POST_SUCCESS_MODES]
    z = np.load(f"{report}/streams.npz")
    success = z["success"].astype(bool)
    assert len(success) == len(meta)
    cal = Calibration.load(cal_path)
    raw = np.array([z[f"Dream2Reward/{k}"].mean() for k in range(len(meta))])
    norm = np.array(
        [cal.apply(m["task"], np.array([x]))[0] for m, x in zip(meta, raw, strict=True)]
    )
    assert np.isfinite(norm).all()
    means = {"raw": raw, "normalized": norm}
    subsets = {"pooled": np.arange(len(meta))}
    subsets |= {p: np.flatnonzero([m["protocol"] == p for m in meta]) for p in ("short", "fixed")}
    tasks = [m["task"] for m in meta]
    iv = auc_intervals(means, success, tasks, subsets, [("normalized", "raw")])
    print("\n".join(interval_tables(iv)))  # the report's own tables
    b = breakdown(means, success, meta)
    for key in ("family", "camera"):
        for g, r in b[key].items():
            print(f"{key} {g:14s} raw {r['raw']:.3f}  normalized {r['normalized']:.3f}")


if __name__ == "__main__":
    main()
