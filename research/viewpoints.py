"""Viewpoint table of issue 47: two `d2r eval` reports of one dataset, side by side, grouped by
where each episode was seen from.

    python -m research.viewpoints REPORT_A REPORT_B --data DATA [--method-a M] [--method-b M]

Groups are the recipe's `viewpoint_kind`s, one row each, and three unions: `corner` (v7's
training camera), `orbit` (new poses from the orbit training distribution) and **held out**:
every other kind (Meta-World's corner2/3/4, the orbit poses farther, higher and lower than the
training range), seen by neither model in training. Each row: episodes, failures, both AUCs and
the paired task-bootstrap interval of A − B (`evaluation.interval.auc_intervals`); then forward
vs reversed expert clips per kind, from each report's metrics.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.data.viewpoint import recorded_kind
from dream2reward.evaluation.comparison import read_streams
from dream2reward.evaluation.interval import auc_intervals
from dream2reward.foundations.errors import DataError

SEEN = ("corner", "orbit")  # the kinds some model here trains on


def groups(kinds: list[str]) -> dict[str, np.ndarray]:
    """Row name -> episode indices: each kind, then the held-out union."""
    kinds_a = np.array(kinds)
    out = {k: np.flatnonzero(kinds_a == k) for k in sorted(set(kinds))}
    out["held out (all but corner, orbit)"] = np.flatnonzero(~np.isin(kinds_a, SEEN))
    return {k: v for k, v in out.items() if len(v)}


def table(a: Path, b: Path, data: Path, method_a: str, method_b: str) -> list[str]:
    ra, rb = read_streams(a, method_a), read_streams(b, method_b)
    if ra["id"] != rb["id"]:
        raise DataError(b, f"holds other episodes than {a}: evaluate both on the same dataset")
    by_id = {r.id: recorded_kind(r.model_extra or {}, r.source) for r in Dataset(data)}
    kinds = [by_id[i] for i in ra["id"]]
    rows = groups(kinds)
    iv = auc_intervals(
        {"A": ra["means"], "B": rb["means"]},
        ra["success"],
        ra["task"],
        {k: v for k, v in rows.items() if len(set(ra["success"][v])) == 2},
        [("A", "B")],
    )
    md = [
        f"A = {a} ({method_a}), B = {b} ({method_b}), on {data}",
        "",
        "| viewpoint | episodes | failed | A | B | A − B [95% task bootstrap] |",
        "|---|---|---|---|---|---|",
    ]
    for name, idx in rows.items():
        failed = int((~ra["success"][idx]).sum())
        if name not in iv["auc"]:
            md.append(f"| {name} | {len(idx)} | {failed} | – | – | one class only |")
            continue
        x, y, d = iv["auc"][name]["A"], iv["auc"][name]["B"], iv["difference"][name]["A − B"]
        span = f"[{d['low']:+.3f}, {d['high']:+.3f}]" if not d["why"] else f"({d['why']})"
        md.append(
            f"| {name} | {len(idx)} | {failed} | {x['value']:.3f} | {y['value']:.3f} "
            f"| {d['value']:+.3f} {span} |"
        )
    md += ["", "| viewpoint | forward vs reversed A | B | clips |", "|---|---|---|---|"]
    da, db = (_direction(r, method) for r, method in ((a, method_a), (b, method_b)))
    for kind in sorted(set(da) | set(db)):
        fa, fb = da.get(kind, {}), db.get(kind, {})
        n = fa.get("episodes", fb.get("episodes", 0))
        md.append(f"| {kind} | {fa.get('auc', np.nan):.3f} | {fb.get('auc', np.nan):.3f} | {n} |")
    return md


def _direction(report: Path, method: str) -> dict:
    m = json.loads((Path(report) / "metrics.json").read_text())
    by = m.get("direction_by_viewpoint", {})
    row = method if method != "paper's reward (w=0)" else "Dream2Reward"
    return {k: v[row] for k, v in by.items() if row in v}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("a", type=Path)
    p.add_argument("b", type=Path)
    p.add_argument("--data", type=Path, required=True, help="the dataset both reports scored")
    p.add_argument("--method-a", default="Dream2Reward")
    p.add_argument("--method-b", default=None)
    args = p.parse_args(argv)
    print(
        "\n".join(table(args.a, args.b, args.data, args.method_a, args.method_b or args.method_a))
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
