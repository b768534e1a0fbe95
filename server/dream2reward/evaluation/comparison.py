"""`d2r compare A B`: is one reward better than another on the same episodes, or within noise?

Two `d2r eval` reports of the same dataset (two checkpoints, two settings, two rows of one
report) are compared on their episode-mean rewards with the paired task bootstrap of
`interval.auc_intervals`: both AUCs are recomputed on the same resampled tasks, so the interval
of A − B is what these episodes can resolve. Both reports must hold the same episodes in the
same order (`streams.npz` records each episode's id since this version of `d2r eval`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dream2reward.evaluation.interval import RESAMPLES, auc_intervals
from dream2reward.foundations.errors import DataError, InputError

EPISODE_KEYS = ("id", "task", "protocol", "dataset")
MAX_RESAMPLES = 100_000  # resamples × episodes floats are held at once


def read_streams(report: Path, method: str) -> dict:
    """Episode means of one row of a report, with the episodes' ids, tasks, protocols and
    labels, and the digest of the dataset's index (`dataset`)."""
    path = Path(report) / "streams.npz"
    if not path.is_file():
        raise DataError(path, "no streams.npz here; pass a directory written by `d2r eval --out`")
    with np.load(path, allow_pickle=False) as z:
        keys = set(z.files)
        if not {f"episode/{k}" for k in EPISODE_KEYS} <= keys:
            raise DataError(
                path,
                "written by an earlier d2r eval (no episode ids); run `d2r eval --out "
                f"{report}` on its dataset again",
            )
        ep = {k: z[f"episode/{k}"].tolist() for k in EPISODE_KEYS}
        ep["dataset"] = ep["dataset"][0]
        if f"{method}/0" not in keys:
            rows = sorted(
                {k.rsplit("/", 1)[0] for k in keys if k.split("/")[0] not in ("clock", "episode")}
                - {"success"}
            )
            raise InputError(f"{report} has no row {method!r}; its rows are: {', '.join(rows)}")
        means = np.array([z[f"{method}/{i}"].mean() for i in range(len(ep["id"]))])
        return {**ep, "success": z["success"].astype(bool), "means": means}


def compare(
    a: Path,
    b: Path,
    method_a: str = "Dream2Reward",
    method_b: str | None = None,
    resamples: int | None = None,
    seed: int = 0,
) -> dict:
    """Pooled and per-protocol AUC of A's and B's rows, with paired intervals of A − B
    (`resamples`: default RESAMPLES, as `d2r eval`'s report)."""
    method_b = method_b or method_a
    if resamples is not None and not 1 <= resamples <= MAX_RESAMPLES:
        raise InputError(f"resamples must be 1..{MAX_RESAMPLES} (each is a row of weights)")
    ra, rb = read_streams(a, method_a), read_streams(b, method_b)
    if ra["dataset"] != rb["dataset"]:
        raise InputError(
            f"{a} and {b} are reports of different datasets (index digests "
            f"{ra['dataset'][:12]} and {rb['dataset'][:12]}); compare two `d2r eval` runs of one"
        )
    if ra["id"] != rb["id"]:
        raise InputError(f"{a} and {b} list the same dataset's episodes differently; rerun both")
    if not np.array_equal(ra["success"], rb["success"]):
        raise InputError(f"{a} and {b} label the same episodes differently; rerun both evals")
    labels = (f"A: {method_a}", f"B: {method_b}")
    protocols = sorted(set(ra["protocol"]))
    subsets = {"pooled": np.arange(len(ra["id"]))}
    if len(protocols) > 1:
        subsets |= {p: np.flatnonzero(np.array(ra["protocol"]) == p) for p in protocols}
    out = auc_intervals(
        dict(zip(labels, (ra["means"], rb["means"]), strict=True)),
        ra["success"],
        ra["task"],
        subsets,
        contrasts=[labels],
        resamples=resamples or RESAMPLES,
        seed=seed,
    )
    counts = {s: (len(i), int((~ra["success"][i]).sum())) for s, i in subsets.items()}
    return {**out, "labels": labels, "counts": counts, "tasks": len(set(ra["task"]))}
