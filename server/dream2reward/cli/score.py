"""`d2r score CLIP --task TEXT`: per-step rewards of one episode file, as CSV/JSON + a PNG trace."""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

from dream2reward.cli.options import add_inference_option


def sample_clip() -> Path:
    """The bundled sample: a held-out Meta-World door-open expert episode (128 px)."""
    return Path(str(resources.files("dream2reward") / "assets" / "sample_clip.npz"))


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("score", help="score one video or npz episode")
    p.add_argument(
        "clip",
        nargs="?",
        type=Path,
        default=None,
        help="an .mp4/.npz episode (default: the bundled sample clip)",
    )
    p.add_argument(
        "--task", default=None, help="goal text (default for the sample clip: its own instruction)"
    )
    p.add_argument(
        "--model",
        type=Path,
        default=None,
        help="checkpoint directory (default: the embedded default model)",
    )
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="frame rate of the clip when it carries no timestamps",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=None,
        help="rewards file, .csv or .json (default: <clip>.rewards.csv here)",
    )
    p.add_argument(
        "--plot", type=Path, default=None, help="PNG trace (default: next to --out); 'none' to skip"
    )
    add_inference_option(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from dream2reward import RewardModel
    from dream2reward.cli.options import inference_settings
    from dream2reward.data.video import read_frames
    from dream2reward.foundations.errors import InputError
    from dream2reward.offline.plotting import plot_trace

    clip = args.clip or sample_clip()
    task = args.task
    if task is None:
        if args.clip is not None:
            raise InputError("--task is required: the goal text the clip should accomplish")
        with np.load(clip) as z:
            task = str(z["task"]) if "task" in z.files else "open the door"
    frames, ts, fps = read_frames(clip)
    model = RewardModel.load(args.model, inference=inference_settings(args))
    scores = model.score_episode(frames, task, fps=args.fps or fps, timestamps=ts)
    out = args.out or Path(f"{clip.stem}.rewards.csv")
    scores.save(out)
    plot = None
    if args.plot is None or str(args.plot).lower() != "none":
        plot = plot_trace(
            scores, args.plot or out.with_suffix(".png"), title=f"{clip.name}: {task!r}"
        )
    v = scores.valid
    print(f"{clip.name}: {len(frames)} frames, {int(v.sum())} scored, task {task!r}")
    print(
        f"  mean raw {scores.mean_raw:+.4f}   angular {np.nanmean(scores.angular):+.4f}   "
        f"magnitude {np.nanmean(scores.magnitude):.4f}"
        + (
            f"   progress {np.nanmean(scores.progress):.4f}"
            if v.any() and not np.isnan(scores.progress[v]).all()
            else ""
        )
    )
    stats = model.engine.calibration.stats
    if stats and task not in stats:
        print(
            f"  note: {task!r} has no calibration of its own: `normalized` uses the pooled "
            "(μ, σ) of the calibrated tasks (`d2r info` lists them); d2r calibrate --model CKPT "
            "--data DEMOS_OF_IT gives it its own"
        )
    fam = model.engine.familiarity
    if fam is not None and fam.unfamiliar(scores.familiarity):
        print(
            f"  warning: the clip is unlike the model's training frames (familiarity "
            f"{scores.episode_familiarity:.3f} < {fam.threshold:.3f}): its rewards are not to be "
            "trusted; another camera or scene? adapt the model: d2r adapt --data YOUR_DEMOS "
            "--out RUN (docs/guide/labelling.md: Your own camera)"
        )
    print(f"  rewards -> {out}" + (f"\n  plot    -> {plot}" if plot else ""))
    return 0
