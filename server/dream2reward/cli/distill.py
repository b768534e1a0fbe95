"""`d2r distill --data DEMOS --out RUN`: the model with a field that takes fewer Euler steps.

The student field is trained to reach the teacher's S-step endpoint in `--student-steps`
(training.distill), on contexts of successful demonstrations only; the result, RUN/model,
keeps the teacher's encoders, progress heads and familiarity signal, and is calibrated on the
same demonstrations. With `--val ROLLOUTS`, teacher and student are scored on them side by
side (success-vs-failure AUC, forward-vs-reversed AUC).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HELP = "a field that reaches its teacher in fewer Euler steps"


def add_stub(sub: argparse._SubParsersAction) -> None:
    """The command's name and help alone: its flags' defaults load torch (DistillConfig)."""
    sub.add_parser("distill", help=HELP)


def add_parser(sub: argparse._SubParsersAction) -> None:
    from dream2reward.training.distill import DistillConfig

    d = DistillConfig()
    p = sub.add_parser("distill", help=HELP)
    p.add_argument(
        "--data", type=Path, action="append", required=True, help="successful demos (repeatable)"
    )
    p.add_argument("--out", type=Path, required=True, help="run directory (RUN/model is served)")
    p.add_argument("--model", default="default", help="the teacher (default: embedded)")
    p.add_argument(
        "--student-steps", type=int, default=d.student_steps, help="the student's Euler steps"
    )
    p.add_argument("--steps", type=int, default=d.steps, help="optimisation steps")
    p.add_argument("--lr", type=float, default=d.lr, help="AdamW learning rate")
    p.add_argument(
        "--contexts", type=int, default=d.contexts, help="contexts with a teacher endpoint"
    )
    p.add_argument(
        "--encoder-runtime",
        choices=["torch", "onnxruntime"],
        default=None,
        help="who runs the student's visual encoder (default: the teacher's)",
    )
    p.add_argument(
        "--calibrate-per-task",
        type=int,
        default=5,
        help="demonstrations per task the student's calibration (mu, sigma) is estimated on",
    )
    p.add_argument(
        "--calibration-data",
        type=Path,
        action="append",
        default=None,
        help="demos of the camera it is served from, for the calibration (default: --data)",
    )
    p.add_argument(
        "--val", type=Path, default=None, help="labelled rollouts: print teacher / student figures"
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dream2reward.cli.adapt import Stage, compare_on
    from dream2reward.cli.calibrate import calibrate
    from dream2reward.model.reward_model import default_model_path
    from dream2reward.training.distill import DistillConfig, distill

    if args.calibrate_per_task < 1 or args.steps < 1 or args.contexts < 1 or args.lr <= 0:
        print(
            "d2r distill: --steps, --contexts and --calibrate-per-task must be at least 1, "
            "--lr above 0",
            file=sys.stderr,
        )
        return 2
    missing = [p for p in [args.val, *(args.calibration_data or [])] if p and not p.exists()]
    if missing:  # before the run, not after it
        print(f"d2r distill: no dataset at {missing[0]}", file=sys.stderr)
        return 2
    teacher = default_model_path() if args.model == "default" else Path(args.model)
    cfg = DistillConfig(
        student_steps=args.student_steps,
        steps=args.steps,
        lr=args.lr,
        contexts=args.contexts,
        runtime=args.encoder_runtime,
    )
    with Stage(f"distil to {cfg.student_steps} Euler step(s)", "distill"):
        model = distill(teacher, args.data, args.out, cfg)
    with Stage("calibrate", "distill"):
        calibrate(model, args.calibration_data or args.data, args.calibrate_per_task)
    if args.val is not None:
        compare_on(args.val, teacher, model, args.out, names=("teacher", "student"))
    print(f"serve it: d2r serve --model {model}")
    return 0
