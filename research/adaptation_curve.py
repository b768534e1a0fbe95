"""The adaptation curve of issue 47: what `d2r adapt` on N successful demonstrations per task
from a user's own camera buys, against what it costs.

    python -m research.adaptation_curve --point 0=REPORT [--point N=REPORT:ADAPT_LOG ...]

Each point is a `d2r eval --out` report of one model on the same labelled rollouts (the user's
validation episodes) and, for an adapted model, the log `d2r adapt` printed (its "CPU min in
all" line and the per-stage wall minutes). Point 0 is the model adapted from (no demos, no
fine-tune). One row per point, in the order given: served-reward AUC with its task-bootstrap
interval (the report's pooled interval), the paper's reward alone (w = 0), forward vs reversed
expert clips, the expert episodes against the failed ones (with `--data`, the rollouts' modes;
successful rollouts of a failure mode left out), and the fine-tune's CPU and wall minutes.
The privileged env reward's AUC on the same episodes is printed once: the ceiling the labels
allow a reward that sees the simulator's state.
"""

from __future__ import annotations

import argparse
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

SERVED, PAPER, ENV = "Dream2Reward", "paper's reward (w=0)", "env reward (privileged)"


@dataclass(frozen=True)
class Point:
    demos_per_task: int
    report: Path
    adapt_log: Path | None = None


def parse_point(text: str) -> Point:
    """'N=REPORT' or 'N=REPORT:ADAPT_LOG'."""
    n, _, rest = text.partition("=")
    report, _, log = rest.partition(":")
    if not n.isdigit() or not report:
        raise argparse.ArgumentTypeError(f"{text!r}: expected N=REPORT[:ADAPT_LOG]")
    return Point(int(n), Path(report), Path(log) if log else None)


def adapt_minutes(log_text: str) -> tuple[float, float]:
    """(CPU minutes in all, wall minutes summed over the stages) from `d2r adapt`'s output."""
    total = re.findall(r"demonstrations, ([\d.]+) CPU min in all", log_text)
    if len(total) != 1:
        raise ValueError("not a finished `d2r adapt` log: no single 'CPU min in all' line")
    walls = re.findall(r"^\[adapt\] [^:\n]+: ([\d.]+) min, [\d.]+ CPU min$", log_text, re.M)
    return float(total[0]), sum(float(w) for w in walls)


def experts_vs_failed(report: Path, modes: dict[str, str]) -> float:
    """AUC of the served reward's episode means: expert episodes against failed episodes."""
    from dream2reward.evaluation.breakdown import auc
    from dream2reward.evaluation.comparison import read_streams

    r = read_streams(report, SERVED)
    expert = np.array([modes[i] == "expert" for i in r["id"]])
    keep = expert | ~r["success"]
    return float(auc(r["means"][keep], r["success"][keep]))


def row(point: Point, modes: dict[str, str] | None = None) -> dict:
    m = json.loads((point.report / "metrics.json").read_text())
    served = m["intervals"]["auc"]["pooled"][SERVED]
    out = {
        "demos_per_task": point.demos_per_task,
        "episodes": m["episodes"],
        "failures": m["failures"],
        "served": served["value"],
        "low": served["low"],
        "high": served["high"],
        "paper": m["methods"][PAPER]["auc"],
        "reversal": m["direction"][SERVED]["auc"],
        "env": m["methods"][ENV]["auc"],
        "experts": math.nan if modes is None else experts_vs_failed(point.report, modes),
        "cpu_min": 0.0,
        "wall_min": 0.0,
    }
    if point.adapt_log is not None:
        out["cpu_min"], out["wall_min"] = adapt_minutes(point.adapt_log.read_text())
    return out


def table(rows: list[dict]) -> list[str]:
    lines = [
        "| demos per task | served AUC [95 % task bootstrap] | experts vs failed | paper's reward "
        "alone | forward vs reversed | fine-tune: CPU min (wall min) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        cost = "—" if r["cpu_min"] == 0 else f"{r['cpu_min']:.1f} ({r['wall_min']:.1f})"
        lines.append(
            f"| {r['demos_per_task']} | {r['served']:.3f} [{r['low']:.3f}, {r['high']:.3f}] | "
            f"{r['experts']:.3f} | {r['paper']:.3f} | {r['reversal']:.3f} | {cost} |"
        )
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--point", type=parse_point, action="append", required=True)
    p.add_argument("--data", type=Path, help="the rollouts evaluated (their modes)")
    args = p.parse_args()
    modes = None
    if args.data is not None:
        from dream2reward.data.dataset import Dataset

        modes = {r.id: (r.model_extra or {}).get("mode", "") for r in Dataset(args.data)}
    rows = [row(pt, modes) for pt in args.point]
    if len({(r["episodes"], r["failures"]) for r in rows}) != 1:
        raise SystemExit("the reports hold different episodes: evaluate every model on one set")
    print(
        f"{rows[0]['episodes']} episodes, {rows[0]['failures']} failed; the privileged env "
        f"reward's AUC {rows[0]['env']:.3f}"
    )
    print("\n".join(table(rows)))


if __name__ == "__main__":
    main()
