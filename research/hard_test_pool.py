"""mw-hard-test ∪ mw-hard-test2: AUCs of the pooled episodes of both sets, with task-bootstrap
intervals (both seeds of a task resampled together), from the two sets' `d2r eval` reports.
Episode means per episode do not depend on which other episodes are scored (each is scored
alone, bitwise), so this is the report a `d2r eval` of the union would give for these rows.
Usage: pool.py NAME=REPORT1,REPORT2[@ROW] [NAME=...]   (first NAME: the headline; ROW: the
report row to read, default Dream2Reward, e.g. "S1p=r1,r2@progress head")"""

import json
import sys
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.evaluation.breakdown import breakdown, episode_meta
from dream2reward.evaluation.comparison import read_streams
from dream2reward.evaluation.interval import auc_intervals, interval_tables


def main() -> None:
    rows = {}
    for arg in sys.argv[1:]:
        name, paths = arg.split("=", 1)
        paths, _, row = paths.partition("@")
        parts = [read_streams(p, row or "Dream2Reward") for p in paths.split(",")]
        rows[name] = {k: [x for p in parts for x in p[k]] for k in ("id", "task", "protocol")}
        rows[name]["success"] = np.concatenate([p["success"] for p in parts])
        rows[name]["means"] = np.concatenate([p["means"] for p in parts])
    first = next(iter(rows.values()))
    for r in rows.values():  # the same episodes in the same order
        assert r["id"] == first["id"] and np.array_equal(r["success"], first["success"])
    assert len(set(first["id"])) == len(first["id"])
    n = len(first["id"])
    subsets = {"pooled": np.arange(n)}
    subsets |= {p: np.flatnonzero(np.array(first["protocol"]) == p) for p in ("short", "fixed")}
    head = next(iter(rows))
    iv = auc_intervals(
        {k: r["means"] for k, r in rows.items()},
        first["success"],
        first["task"],
        subsets,
        [(head, k) for k in rows if k != head],
    )
    print(
        f"{n} episodes ({int((~first['success']).sum())} failed), {len(set(first['task']))} tasks"
    )
    print("\n".join(interval_tables(iv)))  # the report's own tables

    # per failure family and camera on the union, every row (each family against the experts of
    # its protocols, as `d2r eval`'s breakdown): records looked up by id in each report's dataset
    recs = {}
    for path in sys.argv[1].split("=", 1)[1].partition("@")[0].split(","):
        root = json.loads((Path(path) / "metrics.json").read_text())["dataset"]
        recs |= {r.id: r for r in Dataset(root)}
    meta = [episode_meta(recs[i]) for i in first["id"]]
    b = breakdown({k: r["means"] for k, r in rows.items()}, first["success"], meta)
    for key in ("family", "camera"):
        print(f"{key:14s} episodes failed " + " ".join(f"{k:>6s}" for k in rows))
        for g, r in b[key].items():
            print(
                f"{g:14s} {r['episodes']:8d} {r['failures']:6d} "
                + " ".join(f"{r[k]:6.3f}" for k in rows)
            )


if __name__ == "__main__":
    main()
