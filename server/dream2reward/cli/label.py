"""`d2r label --model CKPT --data DIR --out DIR [--ray ADDRESS]`: per-step rewards for a
whole dataset, in this process or as a Ray Data pipeline (same output, bitwise)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from dream2reward.cli.options import add_inference_option, positive_int
from dream2reward_client.step_reward import BETWEEN, USES, RewardSettings


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("label", help="write per-step rewards for every episode of a dataset")
    p.add_argument(
        "--model",
        type=Path,
        default=None,
        help="checkpoint directory (default: embedded model); a baseline checkpoint (d2r "
        "train-baseline) labels with its native reward, with --step-reward raw",
    )
    p.add_argument("--data", type=Path, required=True, help="dataset directory (episodes.jsonl)")
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        help="output dir: index.jsonl, <id>.npz, labeller.json (resumable with the same "
        "checkpoint and settings; refused with others)",
    )
    p.add_argument(
        "--episodes-per-batch",
        type=positive_int,
        default=8,
        metavar="N",
        help="episodes scored in one shared batch, one Ray task with --ray (default: %(default)s)",
    )
    p.add_argument(
        "--threads",
        type=positive_int,
        default=1,
        metavar="N",
        help="torch intra-op threads of every model call; rewards are bitwise reproducible "
        "for a given count (default: %(default)s)",
    )
    p.add_argument(
        "--ray",
        metavar="ADDRESS",
        default=None,
        help="label as a Ray Data pipeline on the cluster at ADDRESS: auto, HOST:PORT, "
        "ray://HOST:PORT, or local to start one here; same output, bitwise (needs the "
        "extra: pip install 'dream2reward[ray]'; default: this process, no Ray)",
    )
    p.add_argument(
        "--ray-actors",
        type=positive_int,
        default=1,
        metavar="N",
        help="with --ray: actors, each loading the model once and taking --threads CPUs "
        "(default: %(default)s)",
    )
    p.add_argument(
        "--step-reward",
        choices=USES,
        default=RewardSettings.use,
        help="per-env-step reward of episodes with env steps: normalized ((raw - mu_task) / "
        "sigma_task, the RL reward; needs a calibrated model) or raw",
    )
    p.add_argument(
        "--between",
        choices=BETWEEN,
        default=RewardSettings.between,
        help="env steps between scored frames: hold the last frame's reward, or spread it "
        "over the steps it covers (as the Gym wrappers' option)",
    )
    p.add_argument(
        "--not-ready-reward",
        type=float,
        default=RewardSettings.not_ready_reward,
        metavar="R",
        help="reward of the first steps, before the model has one",
    )
    p.add_argument(
        "--minari",
        metavar="ID",
        default=None,
        help="also write the episodes that have env steps as the Minari dataset ID (e.g. "
        "metaworld/d2r-v0; with {task} in it, one dataset per task: mw/{task}/d2r-v0) under "
        "MINARI_DATASETS_PATH (~/.minari/datasets), rewards = the step rewards (needs pip "
        "install 'dream2reward[minari]')",
    )
    add_inference_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dream2reward.cli.options import inference_settings

    settings = RewardSettings(
        use=args.step_reward, between=args.between, not_ready_reward=args.not_ready_reward
    )
    inference = inference_settings(args)
    if args.ray is not None:
        from dream2reward.offline.ray_labeling import label_dataset_on_ray

        n = label_dataset_on_ray(
            args.data,
            args.out,
            args.ray,
            model=args.model,
            threads=args.threads,
            inference=inference,
            actors=args.ray_actors,
            episodes_per_batch=args.episodes_per_batch,
            settings=settings,
        )
    else:
        from dream2reward.baselines import load_scorer
        from dream2reward.data.dataset import Dataset
        from dream2reward.offline.labeling import label_dataset, pending_before_load

        # refusals before the model loads (label_dataset checks the loaded model's record
        # again: the same one)
        pending_before_load(
            Dataset(args.data), args.out, args.model, inference, settings, args.threads
        )
        model = load_scorer(args.model, args.threads, inference)
        n = label_dataset(model, args.data, args.out, args.episodes_per_batch, settings=settings)
    print(f"labelled {n} episodes -> {args.out / 'index.jsonl'}")
    warn_unfamiliar(args.out / "index.jsonl")
    if args.minari:
        from dream2reward.offline.minari_export import export_minari_datasets

        for r in export_minari_datasets(args.data, args.out, args.minari):
            left = f" ({r.skipped} without env steps left out)" if r.skipped else ""
            print(f"minari dataset {r.dataset_id}: {r.episodes} episodes{left} -> {r.path}")
            env = r.eval_env
            print(
                f"  eval env: {env.kwargs['env_name']} MT1 seed {env.kwargs['seed']}, "
                f"{env.max_episode_steps} steps"
                if env
                else "  no eval env recorded: only a dataset of one Meta-World task from d2r data "
                "metaworld names one ('{task}' in the id splits by task; older data: regenerate)"
            )
    return 0


def warn_unfamiliar(index: Path) -> None:
    """One warning naming the episodes of OUT/index.jsonl whose frames are unlike the model's
    training frames (familiarity below its threshold), with the remedy."""
    import json

    lines = [json.loads(x) for x in index.read_text().splitlines() if x.strip()]
    bad = [r["id"] for r in lines if r.get("unfamiliar")]
    if bad:
        print(
            f"warning: {len(bad)} of {len(lines)} episodes are unlike the model's training "
            f"frames (familiarity below its threshold; index.jsonl 'unfamiliar'), e.g. "
            f"{', '.join(bad[:3])}: their rewards are not to be trusted. Another camera or "
            "scene? Adapt the model to it: d2r adapt --data YOUR_DEMOS --out RUN "
            "(docs/guide/labelling.md: Your own camera)",
            file=sys.stderr,
        )
