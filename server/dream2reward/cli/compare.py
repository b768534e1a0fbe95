"""`d2r compare A B`: two `d2r eval` reports of one dataset, with paired AUC intervals."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dream2reward.cli.options import positive_int

    p = sub.add_parser(
        "compare",
        help="is A's reward better than B's on the same episodes, or within noise?",
        description="Pooled and per-protocol AUC of one row of each report, and the paired "
        "task-bootstrap interval of their difference. An interval that contains 0 is a "
        "difference these episodes cannot resolve.",
    )
    p.add_argument("a", type=Path, help="a d2r eval --out directory")
    p.add_argument("b", type=Path, help="another, of the same dataset")
    p.add_argument("--method", default="Dream2Reward", help="A's row (and B's, by default)")
    p.add_argument("--method-b", default=None, help="B's row, if another")
    p.add_argument(
        "--resamples",
        type=positive_int,
        default=None,
        help="bootstrap resamples of the tasks (default: as many as d2r eval's report draws)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dream2reward.evaluation.comparison import compare

    r = compare(args.a, args.b, args.method, args.method_b, args.resamples)
    la, lb = r["labels"]
    print(f"A = {args.a} ({la[3:]}), B = {args.b} ({lb[3:]}); {r['tasks']} tasks")
    print(f"{'subset':8s}  {'episodes':>8s}  {'failed':>6s}  A      B      A − B  95% (tasks)")
    for s, (n, failed) in r["counts"].items():
        a, b = r["auc"][s][la], r["auc"][s][lb]
        d = r["difference"][s][f"{la} − {lb}"]
        ci = f"(no interval: {d['why']})" if d["why"] else f"[{d['low']:+.3f}, {d['high']:+.3f}]"
        print(
            f"{s:8s}  {n:8d}  {failed:6d}  {a['value']:.3f}  {b['value']:.3f}  "
            f"{d['value']:+.3f} {ci}"
        )
    return 0
