"""`d2r data metaworld`: render Meta-World demonstrations or labelled evaluation rollouts."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="build datasets")
    dsub = p.add_subparsers(dest="source", required=True)
    m = dsub.add_parser("metaworld", help="render Meta-World v3 episodes (OSMesa)")
    m.add_argument("--out", type=Path, required=True, help="dataset directory (resumable)")
    m.add_argument(
        "--tasks",
        default="all",
        help="comma-separated env names (e.g. reach-v3,door-open-v3) or 'all'",
    )
    m.add_argument("--seeds-per-task", type=int, default=10)
    m.add_argument("--seed-start", type=int, default=0)
    m.add_argument(
        "--modes", default="expert", help="comma-separated: expert,noise,stall,wrong_task,random"
    )
    m.add_argument("--resolution", type=int, default=224)
    m.add_argument(
        "--frame-interval", type=int, default=3, help="env steps per recorded frame (3 -> 26.7 fps)"
    )
    m.add_argument("--tail-steps", type=int, default=16)
    m.add_argument("--noise-std", type=float, default=1.0)
    m.add_argument("--workers", type=int, default=1)
    m.set_defaults(run=run_metaworld)


def run_metaworld(args: argparse.Namespace) -> int:
    from dream2reward.data.metaworld import GeneratorConfig, generate
    from dream2reward.data.metaworld_tasks import ALL_TASKS

    tasks = ALL_TASKS if args.tasks == "all" else tuple(t.strip() for t in args.tasks.split(","))
    cfg = GeneratorConfig(
        tasks=tasks,
        seeds_per_task=args.seeds_per_task,
        seed_start=args.seed_start,
        modes=tuple(m.strip() for m in args.modes.split(",")),
        resolution=args.resolution,
        frame_interval=args.frame_interval,
        tail_steps=args.tail_steps,
        noise_std=args.noise_std,
        workers=args.workers,
    )
    n = generate(cfg, args.out)
    print(f"wrote {n} episodes to {args.out} ({cfg.fps:.3f} fps)")
    return 0
