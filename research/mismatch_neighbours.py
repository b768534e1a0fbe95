"""Session 22 (rule.md): the tasks MN draws each task's mismatched instruction from (its 5
nearest by mean first latent, as `d2r train-baseline --mismatch-near 5` ranks them).
Usage, from the repository root: neighbours.py DATA [K]   (the latent cache of runs/latent-cache)"""

import sys
from pathlib import Path

import numpy as np

from dream2reward.baselines.progress import Mismatch
from dream2reward.baselines.training import _positives, first_latents
from dream2reward.model.checkpoint import load_weights


def main() -> None:
    cfg = load_weights("server/dream2reward/assets/default_model").config
    records, lat, _, _, meta = _positives(
        "progress",
        [sys.argv[1]],
        Path("runs/x"),
        cfg.fps,
        cfg.vision,
        cfg.language,
        "runs/latent-cache",
        False,
    )
    tasks = meta["tasks"]
    task_of = np.array([tasks.index(r.task) for _, r in records])
    k = int(sys.argv[2]) if len(sys.argv) > 2 else 5
    for t, near in zip(
        tasks, Mismatch(0.2, k).others(first_latents(lat, task_of, len(tasks))), strict=True
    ):
        print(f"{t}: " + "; ".join(tasks[j] for j in near))


if __name__ == "__main__":
    main()
