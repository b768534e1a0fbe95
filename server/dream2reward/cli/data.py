"""`d2r data`: build datasets: render Meta-World episodes (`metaworld`), import a folder of
videos (`folder`) or robomimic / LIBERO HDF5 (`hdf5`), or write stand-ins for one's own
recordings from the bundled sample clip (`sample`)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("data", help="build datasets")
    dsub = p.add_subparsers(dest="source", required=True, help="where the episodes come from")
    m = dsub.add_parser("metaworld", help="render Meta-World v3 episodes (OSMesa)")
    m.add_argument("--out", type=Path, required=True, help="dataset directory (resumable)")
    m.add_argument(
        "--tasks",
        default="all",
        help="comma-separated env names (e.g. reach-v3,door-open-v3) or 'all'",
    )
    m.add_argument("--seeds-per-task", type=int, default=10, help="episodes per task and mode")
    m.add_argument(
        "--seed-start", type=int, default=0, help="first seed (keep test seeds apart from training)"
    )
    m.add_argument(
        "--modes",
        default="expert",
        help="comma-separated rollout modes (see dream2reward.data.rollout_modes): expert, "
        "noise, stall, wrong_task, random, undo, reverse, missed_grasp, drop, overshoot, slow, "
        "wrong_target, drift, idle, oscillate, late_stall, smooth_random, disturb_after, "
        "undo_after, wrong_skill; or 'all' (every one but wrong_skill, as before it existed)",
    )
    m.add_argument("--resolution", type=int, default=224, help="square frame size, pixels")
    m.add_argument(
        "--frame-interval", type=int, default=3, help="env steps per recorded frame (3 -> 26.7 fps)"
    )
    m.add_argument(
        "--cameras",
        default=None,
        help="comma-separated INTERVAL:SIZE or INTERVAL:WxH (e.g. 3:224,5:160,8:640x480), one "
        "chosen per task, seed and protocol (overrides --resolution/--frame-interval)",
    )
    m.add_argument(
        "--viewpoints",
        default="corner",
        help="comma-separated camera placements, one chosen per task, seed and protocol: a "
        "Meta-World camera (corner, corner2, corner3, corner4, topview, behindGripper, "
        "gripperPOV), a distribution one pose is drawn from per episode (orbit: what "
        "viewpoint-robust models train on; orbit-far, orbit-high, orbit-low: outside its "
        "ranges), or orbit:AZIMUTH,ELEVATION,DISTANCE (see dream2reward.data.viewpoint)",
    )
    m.add_argument(
        "--wordings",
        default="canonical",
        choices=["canonical", "train", "held-out"],
        help="instruction wordings, one drawn per episode: canonical (one per task), train "
        "(canonical + two paraphrases), held-out (two paraphrases no model trains on)",
    )
    m.add_argument(
        "--protocols", default="short", help="comma-separated: short (ends after success), fixed"
    )
    m.add_argument("--tail-steps", type=int, default=16, help="env steps kept after success")
    m.add_argument(
        "--tail-steps-max",
        type=int,
        default=None,
        help="draw each seed's tail uniformly from [--tail-steps, this]",
    )
    m.add_argument(
        "--episode-steps", type=int, default=300, help="env steps of a fixed-protocol episode"
    )
    m.add_argument(
        "--split-modes",
        action="store_true",
        help="record each failure mode in one protocol per seed (alternating) instead of all",
    )
    m.add_argument(
        "--failures-per-seed",
        type=int,
        default=None,
        help="record only this many failure modes per seed (rotating over tasks and seeds)",
    )
    m.add_argument("--noise-std", type=float, default=1.0, help="std of the action noise mode")
    m.add_argument("--workers", type=int, default=1, help="rendering processes")
    m.set_defaults(run=run_metaworld)
    f = dsub.add_parser("folder", help="import a folder of videos / npz files of one task")
    f.add_argument("src", type=Path, help="folder of videos (mp4/avi/webm) or frame folders")
    f.add_argument("--out", type=Path, required=True, help="dataset directory to write")
    f.add_argument("--task", required=True, help="the goal text of every episode")
    f.add_argument("--fps", type=float, default=None, help="when the files carry no rate")
    f.add_argument(
        "--success",
        choices=["true", "false"],
        default=None,
        help="label every episode (default: unlabelled demonstrations)",
    )
    f.set_defaults(run=run_folder)
    h = dsub.add_parser("hdf5", help="import robomimic / LIBERO HDF5 demonstrations")
    h.add_argument("src", type=Path, nargs="+", help="robomimic / LIBERO HDF5 files")
    h.add_argument("--out", type=Path, required=True, help="dataset directory to write")
    h.add_argument(
        "--camera",
        default="agentview_rgb",
        help="obs key (agentview_image in robomimic, agentview_rgb in LIBERO)",
    )
    h.add_argument("--task", default=None, help="default: the file's language_instruction")
    h.add_argument("--fps", type=float, default=20.0, help="the recording rate of the files")
    h.add_argument("--flip", action="store_true", help="flip frames upright (LIBERO)")
    h.add_argument(
        "--state-keys",
        default=None,
        help="comma-separated obs keys concatenated into each step's observation, for offline "
        "RL (d2r label --minari); default: every low-dimensional obs key, in name order",
    )
    h.set_defaults(run=run_hdf5)
    from dream2reward.cli.sample_data import FORMATS

    s = dsub.add_parser(
        "sample",
        help="stand-ins for your own recordings, from the bundled sample clip (door-open)",
        description=(
            "Write the bundled sample clip (a Meta-World door-open expert episode) as a "
            "stand-in for a user's own data: a labelled dataset of six variants (forward, "
            "reversed, first half, second half, every other frame, a still), a folder of the "
            "three successful ones as .mp4, the same as LIBERO-style HDF5, or one .mp4."
        ),
    )
    s.add_argument("out", type=Path, help="where to write: a directory, a .mp4 or a .hdf5 file")
    s.add_argument(
        "--format",
        choices=FORMATS,
        default=None,
        help="dataset: six labelled variants (d2r label / eval); videos: a folder of the three "
        "successful ones as .mp4 (d2r data folder); hdf5: the same three in the LIBERO layout, "
        "upside down (d2r data hdf5 --flip); mp4: the clip (default: .mp4 -> mp4, "
        ".hdf5/.h5 -> hdf5, else dataset)",
    )
    s.set_defaults(run=run_sample)


def run_metaworld(args: argparse.Namespace) -> int:
    from dream2reward.data.metaworld import Camera, GeneratorConfig, generate
    from dream2reward.data.metaworld_tasks import ALL_TASKS
    from dream2reward.data.rollout_modes import ALL_FLAG_MODES
    from dream2reward.data.viewpoint import ViewSpec

    tasks = ALL_TASKS if args.tasks == "all" else _csv(args.tasks)
    cameras = (
        tuple(Camera.parse(c) for c in _csv(args.cameras))
        if args.cameras
        else (Camera(args.frame_interval, args.resolution, args.resolution),)
    )
    cfg = GeneratorConfig(
        tasks=tasks,
        seeds_per_task=args.seeds_per_task,
        seed_start=args.seed_start,
        modes=ALL_FLAG_MODES if args.modes == "all" else _csv(args.modes),
        cameras=cameras,
        viewpoints=tuple(ViewSpec.parse(v) for v in _csv(args.viewpoints)),
        wordings=args.wordings,
        protocols=_csv(args.protocols),
        tail_steps=args.tail_steps,
        tail_steps_max=args.tail_steps_max,
        episode_steps=args.episode_steps,
        split_modes=args.split_modes,
        failures_per_seed=args.failures_per_seed,
        noise_std=args.noise_std,
        workers=args.workers,
    )
    n = generate(cfg, args.out)
    views = "" if args.viewpoints == "corner" else f"; viewpoints {args.viewpoints}"
    print(f"wrote {n} episodes to {args.out} (cameras {', '.join(map(str, cameras))}{views})")
    return 0


def run_sample(args: argparse.Namespace) -> int:
    from dream2reward.cli.sample_data import write_sample

    print(f"wrote {write_sample(args.out, args.format)} -> {args.out}")
    return 0


def _csv(text: str) -> tuple[str, ...]:
    return tuple(t.strip() for t in text.split(",") if t.strip())


def _report(rep, out) -> int:
    for problem in rep.skipped:
        print(f"skipped: {problem}")
    notes = [f"{len(rep.skipped)} skipped"] * bool(rep.skipped)
    notes += [f"{rep.present} already present"] * bool(rep.present)
    print(f"wrote {rep.written} episodes to {out}" + (f" ({', '.join(notes)})" if notes else ""))
    return 0


def run_folder(args: argparse.Namespace) -> int:
    from dream2reward.data.readers import import_video_folder

    success = None if args.success is None else args.success == "true"
    return _report(import_video_folder(args.src, args.out, args.task, args.fps, success), args.out)


def run_hdf5(args: argparse.Namespace) -> int:
    from dream2reward.data.readers import ImportReport, import_hdf5

    total = ImportReport()
    for src in args.src:
        keys = tuple(args.state_keys.split(",")) if args.state_keys else None
        rep = import_hdf5(
            src, args.out, args.camera, args.task, args.fps, args.flip, state_keys=keys
        )
        total.written += rep.written
        total.skipped += rep.skipped
        total.present += rep.present
    return _report(total, args.out)
