"""`d2r train-baseline --kind progress|goal --data DIR --out DIR`: comparison baselines trained
on the same positives with the same frozen encoders; `d2r eval` scores them side by side."""

from __future__ import annotations

import argparse
from pathlib import Path

from dream2reward.baselines.labels import LABELS, MAX_MISMATCH_P, MAX_REWIND_COST
from dream2reward.cli.options import positive_int


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train-baseline", help="train a progress or goal-similarity baseline")
    p.add_argument(
        "--kind",
        choices=["progress", "goal"],
        required=True,
        help="progress: regress normalised time t/T of demos; goal: cosine to the final latent",
    )
    p.add_argument(
        "--data", type=Path, action="append", required=True, help="dataset directory (repeatable)"
    )
    p.add_argument("--out", type=Path, required=True, help="run directory")
    p.add_argument(
        "--like",
        type=Path,
        default=None,
        help="copy encoders and grid fps from this Dream2Reward checkpoint",
    )
    p.add_argument("--fps", type=float, default=None, help="grid rate (default: the datasets' own)")
    p.add_argument("--steps", type=positive_int, default=2000, help="optimiser steps")
    p.add_argument("--seed", type=int, default=0, help="sampling and initialisation seed")
    p.add_argument(
        "--threads", type=positive_int, default=1, help="torch intra-op threads of the training (1)"
    )
    p.add_argument(
        "--batch-size", type=positive_int, default=64, help="sequences per optimiser step"
    )
    p.add_argument(
        "--history", type=positive_int, default=4, help="progress: grid latents the regressor reads"
    )
    p.add_argument(
        "--label",
        choices=LABELS,
        default="time",
        help="progress: regress t/T of each clip (time, ReWiND's), or min(1, t/t*) with t* the "
        "first successful step in the clip's recorded env steps (success), or half of that "
        "plus half [t >= t*], a jump at success (done)",
    )
    p.add_argument(
        "--rewind-cost",
        type=float,
        default=1.0,
        help="progress: a rewound frame's label is y_k - c (y_k - y_s) for split point k, floored "
        "at 0; 1 keeps its own progress (ReWiND's), 2 makes undoing cost twice what it undid "
        f"(0..{MAX_REWIND_COST:g})",
    )
    p.add_argument(
        "--mismatch-p",
        type=float,
        default=0.0,
        help="progress: the share of sequences paired with another task's instruction and "
        f"labelled 0 (ReWiND's video-language mismatch; 0..{MAX_MISMATCH_P:g}, default 0)",
    )
    p.add_argument(
        "--mismatch-near",
        type=int,
        default=0,
        help="progress: draw a mismatched instruction from the K tasks whose demonstrations "
        "start most alike (hard negatives); 0, the default, draws from every other task",
    )
    p.add_argument("--width", type=positive_int, default=None, help="progress: network width (64)")
    p.add_argument("--depth", type=positive_int, default=None, help="progress: FiLM blocks (2)")
    p.add_argument("--cache-dir", default=None, help="latent cache (default: next to --out)")
    p.set_defaults(run=run)
    m = sub.add_parser(
        "mix-heads",
        help="one progress head from several: p = sum of w_i p_i / sum of w (for a checkpoint's "
        "progress/)",
    )
    m.add_argument(
        "--head",
        action="append",
        required=True,
        metavar="DIR=W",
        help="a `d2r train-baseline --kind progress` head and its weight w (repeatable, 2-8)",
    )
    m.add_argument("--out", type=Path, required=True, help="the mixture's directory")
    m.set_defaults(run=run_mix)


def run(args: argparse.Namespace) -> int:
    from dream2reward.baselines.progress import Mismatch
    from dream2reward.baselines.training import train_baseline
    from dream2reward.data.dataset import Dataset
    from dream2reward.foundations.errors import DataError, InputError
    from dream2reward.model.config import ModelConfig
    from dream2reward.model.context import context_span

    labelling = (args.label != "time", args.rewind_cost != 1.0, args.mismatch_p, args.mismatch_near)
    if args.kind != "progress" and any(labelling):
        raise InputError(
            "--label, --rewind-cost and --mismatch-* choose a progress baseline's labels; leave "
            "them out with --kind goal"
        )
    mismatch = Mismatch(args.mismatch_p, args.mismatch_near)  # its limits, before any work
    m = ModelConfig()
    vision, language, fps = m.vision, m.language, args.fps
    if args.like is not None:
        from dream2reward.model.checkpoint import load_weights

        cfg = load_weights(args.like).config
        vision, language, fps = cfg.vision, cfg.language, fps or cfg.fps
        span = context_span(cfg.history, cfg.history_stride, cfg.horizon)
        if args.kind == "progress" and args.history > span:  # refused before training
            raise InputError(
                f"--history {args.history}: a progress head of {args.like} may read at most "
                f"{span} grid latents (its context span), or the model will not load it"
            )
    if fps is None:
        rates = {r.fps for d in args.data for r in Dataset(d)}
        if len(rates) != 1 or None in rates:
            raise DataError(args.data[0], "pass --fps or --like to choose the grid")
        fps = rates.pop()
    path = train_baseline(
        args.kind,
        args.data,
        args.out,
        fps,
        vision,
        language,
        args.steps,
        batch_size=args.batch_size,
        history=args.history,
        seed=args.seed,
        cache_dir=args.cache_dir,
        threads=args.threads,
        label=args.label,
        rewind_cost=args.rewind_cost,
        mismatch=mismatch,
        net={k: v for k, v in (("width", args.width), ("depth", args.depth)) if v is not None},
    )
    print(f"{args.kind} baseline -> {path}")
    if args.kind == "progress" and args.label != "time":
        import json

        meta = json.loads((path / "baseline.json").read_text())
        n, total = meta["label_fallback_episodes"], meta["train_episodes"]
        if n:
            print(
                f"warning: {n} of {total} demonstrations recorded no success flag (or no frame "
                "after it); their labels reach 1 at their last frame, as with --label time"
            )
    return 0


def run_mix(args: argparse.Namespace) -> int:
    from dream2reward.baselines.mixture import mix_heads
    from dream2reward.foundations.errors import InputError

    heads = []
    for spec in args.head:
        path, sep, w = spec.rpartition("=")
        try:
            heads.append((Path(path), float(w)))
        except ValueError:
            sep = ""
        if not sep or not path:
            raise InputError(f"--head {spec!r}: give DIR=W, a head's directory and its weight")
    total = mix_heads(heads, args.out)
    print(
        f"mixture of {len(heads)} progress heads -> {args.out}; as a checkpoint's progress/, serve "
        f"it at progress_weight {total:g} for r + "
        + " + ".join(f"{w:g}·p_{i}" for i, (_, w) in enumerate(heads))
        + ", then d2r calibrate that checkpoint (its old calibration no longer holds)"
    )
    return 0
