"""`d2r eval --model CKPT --data DIR --out REPORT_DIR`: the paper's diagnostics, side by side."""

from __future__ import annotations

import argparse
from pathlib import Path

from dream2reward.cli.options import add_inference_option


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("eval", help="evaluate on a labelled dataset; writes report.md")
    p.add_argument("--model", type=Path, default=None, help="checkpoint (default: embedded)")
    p.add_argument("--data", type=Path, required=True, help="labelled dataset")
    p.add_argument("--out", type=Path, required=True, help="report directory")
    p.add_argument(
        "--baseline",
        type=Path,
        action="append",
        default=[],
        help="a d2r train-baseline checkpoint (repeatable)",
    )
    p.add_argument(
        "--no-language-model",
        type=Path,
        default=None,
        help="a model trained with --no-language, for that ablation",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help="skip the denoising-energy control and the wrong-language pass (baselines and "
        "--no-language-model still run if given)",
    )
    p.add_argument(
        "--progress-weight",
        type=float,
        default=None,
        metavar="W",
        help="also report r^raw + W x progress per step (needs one progress --baseline)",
    )
    p.add_argument(
        "--instructions",
        choices=["canonical", "train", "held-out"],
        default=None,
        help="score each Meta-World episode under one of its task's wordings of this split "
        "(data/wordings.py) instead of its recorded text: held-out against canonical measures "
        "what rewording costs, on the same frames (default: the recorded text)",
    )
    add_inference_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dream2reward.cli.options import inference_settings
    from dream2reward.evaluation.runner import evaluate

    r = evaluate(
        args.model,
        args.data,
        args.out,
        args.baseline,
        args.no_language_model,
        quick=args.quick,
        inference=inference_settings(args),
        progress_weight=args.progress_weight,
        instructions=args.instructions,
    )
    print(f"{r['episodes']} episodes ({r['failures']} failed), {r['tasks']} tasks")
    iv = r["intervals"]["auc"]["pooled"]  # task-bootstrap interval of the pooled AUC
    w = max(map(len, r["methods"]))
    print(f"{'method':{w}s}  AUC    95% (tasks)     macro  gap")
    for name, m in r["methods"].items():
        x = iv[name]
        ci = f"(no interval: {x['why']})" if x["why"] else f"[{x['low']:.3f}, {x['high']:.3f}]"
        print(f"{name:{w}s}  {m['auc']:.3f}  {ci}  {m['macro_auc']:.3f}  {m['gap']:+.3f}")
    for name, row in r["breakdown"]["protocol"].items():
        print(
            f"protocol {name}: "
            + "  ".join(f"{k} {v:.3f}" for k, v in row.items() if k in r["methods"])
        )
    for name, row in r.get("direction", {}).items():
        print(f"forward vs reversed ({name}): AUC {row['auc']:.3f}")
    lr = r.get("log_ratio", {}).get("all")
    if lr:
        print(f"successful transitions: median |log rho| {lr['median_abs']:.3f}")
    print(f"report -> {args.out / 'report.md'}")
    return 0
