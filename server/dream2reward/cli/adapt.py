"""`d2r adapt --data MY_DEMOS --out RUN`: the model adapted to your own camera (and wordings) from
a handful of your successful demonstrations, in one command.

1. The field, warm-started from `--model` (default: the embedded model), is fine-tuned on the
   demonstrations (`d2r train --init`; successful demonstrations only, as always). A start
   distilled to fewer Euler steps (`d2r distill`) is fine-tuned as a flow again, so the
   adapted field is integrated with its teacher's steps (`d2r distill` it again for speed).
2. The progress term: `--heads train` fits a new progress head on the same demonstrations
   (label `success` where the episodes recorded the env's success flag, else `time`) and
   serves it at weight 1; `--heads drop` serves without one (progress_weight 0: the paper's
   reward alone; GetModelInfo says has_progress_head false). The original heads are never
   kept: they were trained on another camera's frames.
3. Calibration (per-task μ, σ) and, from 10 demonstrations, the familiarity signal
   (model.familiarity) on the same demonstrations: the adapted model knows its new camera.
4. With `--val ROLLOUTS` (a labelled dataset of your rollouts, successes and failures), the
   before / after figures: success-vs-failure AUC of the served reward, of the paper's reward
   alone, and forward-vs-reversed AUC of the experts.

Each stage prints its wall and CPU time. The result is `RUN/model`, a checkpoint for
`d2r serve --model RUN/model`.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("adapt", help="adapt the model to your camera from a few demonstrations")
    p.add_argument(
        "--data", type=Path, action="append", required=True, help="successful demos (repeatable)"
    )
    p.add_argument("--out", type=Path, required=True, help="run directory (RUN/model is served)")
    p.add_argument(
        "--model", default="default", help="checkpoint to start from (default: embedded)"
    )
    # the recipe's defaults, chosen on a validation set (docs/research/adaptation): about 15
    # CPU minutes on a 2-core machine for 10 demonstrations per task of 12 tasks
    p.add_argument("--steps", type=int, default=1200, help="field fine-tuning steps")
    p.add_argument("--lr", type=float, default=3e-4, help="field fine-tuning learning rate")
    p.add_argument(
        "--ema-decay",
        type=float,
        default=None,
        help="EMA decay of the served field (default: 1 - 10/steps, at most 0.999, so the "
        "served weights follow a short fine-tune instead of staying near the start)",
    )
    p.add_argument(
        "--heads",
        choices=["train", "drop"],
        default="train",
        help="train: a new progress head on the demos; drop: serve the paper's reward alone",
    )
    p.add_argument("--head-steps", type=int, default=2000, help="progress head training steps")
    p.add_argument(
        "--calibrate-per-task",
        type=int,
        default=5,
        help="demonstrations per task the calibration (mu, sigma) is estimated on",
    )
    p.add_argument(
        "--val", type=Path, default=None, help="labelled rollouts: print before / after figures"
    )
    p.set_defaults(run=run)


class Stage:
    """Wall and CPU seconds of one stage (CPU: every thread of this process)."""

    def __init__(self, name: str, command: str = "adapt"):
        self.name, self.command = name, command

    def __enter__(self) -> Stage:
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        print(f"[{self.command}] {self.name} ...", flush=True)
        return self

    def __exit__(self, *exc) -> None:
        self.wall = time.perf_counter() - self.wall
        self.cpu = time.process_time() - self.cpu
        if exc[0] is None:
            took = f"{self.wall / 60:.1f} min, {self.cpu / 60:.1f} CPU min"
            print(f"[{self.command}] {self.name}: {took}")


def run(args: argparse.Namespace) -> int:
    from dream2reward.cli.calibrate import calibrate
    from dream2reward.cli.familiarity import fit_familiarity
    from dream2reward.model import progress_head
    from dream2reward.model.checkpoint import load_weights, update_config
    from dream2reward.model.familiarity import FILE as FAMILIARITY
    from dream2reward.model.familiarity import HELD_OUT_EVERY
    from dream2reward.model.reward_model import default_model_path
    from dream2reward.training.trainer import TrainConfig, positive_episodes, train

    if args.ema_decay is not None and not 0.0 < args.ema_decay < 1.0:
        print(f"d2r adapt: --ema-decay {args.ema_decay}: pass a decay in (0, 1)", file=sys.stderr)
        return 2
    if args.calibrate_per_task < 1:
        print("d2r adapt: --calibrate-per-task must be at least 1", file=sys.stderr)
        return 2
    start = default_model_path() if args.model == "default" else Path(args.model)
    weights = load_weights(start)
    base = weights.config
    distilled = weights.meta.get("distilled")
    if distilled:  # fine-tuning trains a flow again: integrate it as the teacher was
        base = base.replace(ode_steps=int(distilled["teacher_steps"]))
    records = positive_episodes(args.data)  # refuses a failure before any work
    stages = []
    with Stage("fine-tune the field") as st:
        cfg = TrainConfig(
            steps=args.steps,
            lr=args.lr,
            init=str(start),
            val_fraction=0.0,
            ema_decay=ema_decay(args.steps) if args.ema_decay is None else args.ema_decay,
        )
        field = train(args.data, args.out / "field", base, cfg)
    stages.append(st)
    model = args.out / "model"
    shutil.rmtree(model, ignore_errors=True)
    shutil.copytree(field, model)
    shutil.rmtree(model / progress_head.DIR, ignore_errors=True)  # the old camera's heads
    if args.heads == "train":
        from dream2reward.baselines.training import train_baseline

        label = "success" if all(r.env_steps for _, r in records) else "time"
        with Stage(f"train a progress head (label {label})") as st:
            head = train_baseline(
                "progress",
                args.data,
                args.out / "head",
                base.fps,
                base.vision,
                base.language,
                args.head_steps,
                label=label,
                cache_dir=args.out / "latent-cache",
            )
        stages.append(st)
        shutil.copytree(head, model / progress_head.DIR)
        update_config(model, progress_weight=1.0)
    else:
        update_config(model, progress_weight=0.0)
    with Stage("calibrate") as st:
        calibrate(model, args.data, max_per_task=args.calibrate_per_task)
    stages.append(st)
    (model / FAMILIARITY).unlink(missing_ok=True)  # the old camera's frames
    if len(records) >= 2 * HELD_OUT_EVERY:
        with Stage("fit familiarity") as st:
            fit_familiarity(model, args.data)
        stages.append(st)
    else:
        print(f"[adapt] no familiarity (it needs {2 * HELD_OUT_EVERY} demonstrations)")
    total = sum(s.cpu for s in stages) / 60
    print(f"[adapt] {model}: {len(records)} demonstrations, {total:.1f} CPU min in all")
    if args.val is not None:
        compare_on(args.val, start, model, args.out)
    print(f"serve it: d2r serve --model {model}")
    return 0


def ema_decay(steps: int) -> float:
    """The served field's EMA decay for a fine-tune of `steps`: its window (1 / (1 - decay))
    a tenth of the run, so the start's weights are forgotten by the end (0.999^600 keeps 55 %
    of them; (1 - 10/600)^600 keeps 0.004 %), and at most training's 0.999."""
    return min(0.999, 1.0 - 10.0 / max(steps, 20))


def compare_on(
    val: Path, before: Path, after: Path, out: Path, names: tuple[str, str] = ("before", "after")
) -> None:
    """Print the figures of two models (before / after) on the user's labelled rollouts."""
    from dream2reward.evaluation.runner import PAPER, evaluate

    rows = []
    for name, m in zip(names, (before, after), strict=True):
        r = evaluate(m, val, out / f"eval-{name}", quick=True, progress=True)
        methods, d = r["methods"], r.get("direction", {}).get("Dream2Reward", {})
        paper = methods.get(PAPER, methods["Dream2Reward"])["auc"]
        rows.append((name, methods["Dream2Reward"]["auc"], paper, d.get("auc", float("nan"))))
    print(f"\non {val} ({r['episodes']} episodes, {r['failures']} failed):")
    print("         served AUC   paper's reward AUC   forward vs reversed")
    for name, served, paper, rev in rows:
        print(f"{name:>8} {served:10.3f} {paper:20.3f} {rev:21.3f}")
