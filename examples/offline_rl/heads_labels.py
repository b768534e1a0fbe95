"""The progress heads' estimate alone as a step reward, from a `d2r label` output.

`d2r label` writes every frame's p_t (the served model's progress heads, `progress` in each
OUT/<id>.npz) beside the reward. This writes a copy of those labels whose step reward is p_t,
mapped onto env steps exactly as `d2r label` maps the served reward (`offline.step_rewards`,
"hold": each env step gets its latest grid frame's value, 0 before the first), and exports it
as one Minari dataset per task, for examples/offline_rl/run.py's `heads` method:

    python examples/offline_rl/heads_labels.py --data data/rl-offline --labels labels/rl-d2r \
        --out labels/rl-heads --minari 'mw-offline/{task}/heads-v0'
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

import numpy as np


def heads_step_rewards(frame_progress, frame_valid, frame_times, step_times):
    """(step_reward, step_ready): the progress heads' p_t over the env steps, by the same
    default settings `d2r label` maps the served reward with (RewardSettings: "hold", 0)."""
    from dream2reward.offline.step_rewards import step_rewards
    from dream2reward_client.step_reward import RewardSettings

    s = RewardSettings()
    return step_rewards(
        frame_times, frame_progress, frame_valid, step_times, s.between, s.not_ready_reward
    )


def write_heads_labels(data: Path, labels: Path, out: Path) -> int:
    """Copy `labels` to `out` with step_reward = p_t; returns the episodes written."""
    from dream2reward.data.dataset import Dataset

    ds = Dataset(data)
    out.mkdir(parents=True, exist_ok=True)
    n = 0
    for rec in ds:
        if not rec.env_steps:  # no env steps, no step reward (d2r label writes none either)
            continue
        src = labels / f"{rec.id}.npz"
        if not src.exists():
            raise SystemExit(f"{src}: no labels for episode {rec.id!r}: run d2r label on {data}")
        with np.load(src, allow_pickle=False) as z:
            arrays = dict(z)
        if not np.isfinite(arrays["progress"][arrays["valid"]]).any():
            raise SystemExit(f"{src}: no progress values (a model without progress heads?)")
        steps = ds.load(rec).steps
        arrays["step_reward"], arrays["step_ready"] = heads_step_rewards(
            arrays["progress"], arrays["valid"], arrays["timestamps"], steps.timestamps
        )
        np.savez(out / f"{rec.id}.npz", **arrays)
        n += 1
    shutil.copy(labels / "index.jsonl", out / "index.jsonl")
    return n


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="the dataset d2r label read")
    p.add_argument("--labels", type=Path, required=True, help="d2r label's output")
    p.add_argument("--out", type=Path, required=True, help="labels with step_reward = p_t")
    p.add_argument("--minari", default=None, help="Minari ID, e.g. mw-offline/{task}/heads-v0")
    args = p.parse_args(argv)
    n = write_heads_labels(args.data, args.labels, args.out)
    print(f"{n} episodes -> {args.out}")
    if args.minari:
        from dream2reward.offline.minari_export import export_minari_datasets

        for r in export_minari_datasets(args.data, args.out, args.minari):
            print(f"minari dataset {r.dataset_id}: {r.episodes} episodes -> {r.path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
