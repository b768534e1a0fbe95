"""`d2r calibrate`: estimate per-task (μ, σ) of the raw reward and store them with the model;
optionally choose the deployment horizon h (any trained offset) and the reward's ε_num first
(the paper's 1e-6 or the checkpoint's motion floor at h)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="per-task reward normalisation statistics")
    p.add_argument("--model", type=Path, required=True, help="checkpoint directory (updated)")
    p.add_argument(
        "--data",
        type=Path,
        action="append",
        required=True,
        help="dataset(s) available before policy learning (repeatable)",
    )
    p.add_argument(
        "--max-per-task",
        type=int,
        default=None,
        help="use at most this many episodes of each task (default: all)",
    )
    p.add_argument(
        "--horizon",
        type=int,
        default=None,
        help="set the deployment horizon h (grid steps of the scored transition z_t - z_{t-h}; "
        "one of the trained offsets K) before calibrating (default: keep the checkpoint's)",
    )
    p.add_argument(
        "--eps-num",
        default=None,
        help="set the reward's ε_num before calibrating: 'floor' (the motion noise floor "
        "measured on the training latents at h, see MODEL_CARD.md), 'paper' (1e-6) or a number "
        "(default: keep the checkpoint's)",
    )
    p.add_argument(
        "--eps-rest",
        default=None,
        help="set the cosine's rest coordinate ε_rest before calibrating: 'floor' (the motion "
        "floor at h: two displacements both below it agree), 'off' (0, the paper's cosine) or a "
        "number (default: keep the checkpoint's)",
    )
    p.add_argument(
        "--ode-steps",
        type=int,
        default=None,
        help="set the Euler steps of the field's integration before calibrating (fewer: "
        "faster, coarser; MODEL_CARD.md measures 5 against 10) (default: keep the checkpoint's)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dream2reward.model.checkpoint import CALIBRATION

    if args.horizon is not None:
        _set_horizon(args.model, args.horizon, keep_eps=args.eps_num is None)
    if args.eps_num is not None:
        _set_constant(args.model, "eps_num", args.eps_num)
    if args.eps_rest is not None:
        _set_constant(args.model, "eps_rest", args.eps_rest)
    if args.ode_steps is not None:
        _update(
            args.model,
            f"--ode-steps {args.ode_steps}",
            f"ode_steps = {args.ode_steps}",
            ode_steps=args.ode_steps,
        )
    changed = (args.horizon, args.eps_num, args.eps_rest, args.ode_steps) != (None,) * 4
    if changed:  # the old statistics were of another raw reward: the model is uncalibrated
        (Path(args.model) / CALIBRATION).unlink(missing_ok=True)
    calibrate(args.model, args.data, args.max_per_task)
    return 0


def calibrate(model_dir: Path, data: list[Path], max_per_task: int | None = None) -> None:
    """Estimate and save `model_dir`'s per-task (μ, σ) of the raw reward on `data`."""
    from tqdm import tqdm

    from dream2reward import EpisodeInput, RewardModel
    from dream2reward.data.dataset import Dataset
    from dream2reward.model.calibration import POOLED, Calibration
    from dream2reward.model.checkpoint import CALIBRATION
    from dream2reward.model.reward_identity import measured

    model = RewardModel.load(model_dir)
    by_task: dict[str, list] = {}
    for d in data:
        ds = Dataset(d)
        seen: dict[str, int] = {}
        recs = []
        for rec in ds.records:
            seen[rec.task] = seen.get(rec.task, 0) + 1
            if max_per_task is None or seen[rec.task] <= max_per_task:
                recs.append(rec)
        for rec in tqdm(recs, desc=f"calibrate {ds.root.name}", unit="ep"):
            ep = ds.load(rec)
            s = model.score_episodes([EpisodeInput(ep.frames, ep.task, timestamps=ep.timestamps)])[
                0
            ]
            by_task.setdefault(ep.task, []).append(s.raw[s.valid])
    cal = Calibration.estimate(by_task, measured=measured(model_dir))
    cal.save(Path(model_dir) / CALIBRATION)
    mu, sigma = cal.stats[POOLED]
    print(
        f"calibrated {len(cal.stats) - 1} tasks (pooled μ={mu:+.4f}, σ={sigma:.4f}) "
        f"-> {Path(model_dir) / CALIBRATION}"
    )


def _set_constant(model: Path, name: str, choice: str) -> None:
    """Set the reward constant `name` (eps_num or eps_rest) from 'floor', the paper's value
    ('paper' / 'off') or a number."""
    from dataclasses import replace

    from dream2reward.foundations.errors import CheckpointError, InputError
    from dream2reward.model.checkpoint import load_weights, motion_floor
    from dream2reward.model.reward import RewardParams

    w = load_weights(model)
    paper = {"eps_num": "paper", "eps_rest": "off"}[name]
    flag = "--" + name.replace("_", "-")
    if choice == "floor":
        eps = motion_floor(w.meta, w.config.horizon)
        if eps is None:
            raise CheckpointError(
                f"{model} stores no motion statistics at h={w.config.horizon}; retrain, "
                "or pass a number"
            )
    elif choice == paper:
        eps = getattr(RewardParams(), name)
    else:
        try:
            eps = float(choice)
        except ValueError:
            raise InputError(f"{flag} {choice!r}: expected floor, {paper} or a number") from None
    try:  # RewardParams range-checks the constants
        reward = replace(w.config.reward, **{name: eps})
    except ValueError as e:
        raise InputError(f"{flag} {choice!r}: {e}") from None
    _update(
        model,
        f"{flag} {choice!r}",
        f"{name} = {eps:.6g}",
        reward=reward,
    )


def _set_horizon(model: Path, horizon: int, keep_eps: bool) -> None:
    from dream2reward.model.checkpoint import load_weights, motion_floor

    _update(model, f"--horizon {horizon}", f"h = {horizon}", horizon=horizon)
    w = load_weights(model)
    floor = motion_floor(w.meta, horizon)
    if keep_eps and floor is not None and floor != w.config.reward.eps_num:
        print(
            f"note: ε_num stays {w.config.reward.eps_num:.6g}; the motion floor at h={horizon} "
            f"is {floor:.6g} (--eps-num floor uses it)"
        )


def _update(model: Path, flag: str, done: str, **changes) -> None:
    """checkpoint.update_config, its refusal as a one-line InputError naming the flag."""
    from dream2reward.foundations.errors import InputError
    from dream2reward.model.checkpoint import CONFIG, update_config

    try:
        update_config(model, **changes)
    except ValueError as e:
        raise InputError(f"{flag}: {e}") from None
    print(f"{done} -> {model / CONFIG}")
