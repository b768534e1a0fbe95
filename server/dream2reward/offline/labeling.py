"""`d2r label`: per-step rewards for every episode of a dataset (offline-RL labelling).

    OUT/index.jsonl        one line per episode: id, task, file, steps, valid steps, mean raw,
                           success label (if any)
    OUT/<episode id>.npz   raw, angular, magnitude, log_ratio, normalized, valid, timestamps,
                           grid_step (one entry per input frame)

Episodes are scored in shared batches; re-running skips episodes already labelled (each
file is written atomically, the index line after it).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import Dataset
from dream2reward.model.reward_model import EpisodeInput, RewardModel


def label_dataset(
    model: RewardModel,
    data: str | Path,
    out: str | Path,
    episodes_per_batch: int = 8,
    progress: bool = True,
) -> int:
    from tqdm import tqdm

    ds, out = Dataset(data), Path(out)
    out.mkdir(parents=True, exist_ok=True)
    index = out / "index.jsonl"
    done = set()
    if index.exists():
        done = {json.loads(line)["id"] for line in index.read_text().splitlines() if line.strip()}
    todo = [r for r in ds if r.id not in done]
    bar = tqdm(
        total=len(ds), initial=len(ds) - len(todo), desc="label", unit="ep", disable=not progress
    )
    for b in range(0, len(todo), episodes_per_batch):
        recs = todo[b : b + episodes_per_batch]
        eps = [ds.load(r) for r in recs]
        scores = model.score_episodes(
            [EpisodeInput(e.frames, e.task, timestamps=e.timestamps) for e in eps]
        )
        with index.open("a") as f:
            for rec, s in zip(recs, scores, strict=True):
                tmp = out / f"{rec.id}.tmp.npz"
                s.save(tmp)
                tmp.replace(out / f"{rec.id}.npz")
                f.write(
                    json.dumps(
                        {
                            "id": rec.id,
                            "task": rec.task,
                            "file": f"{rec.id}.npz",
                            "steps": len(s),
                            "valid_steps": int(s.valid.sum()),
                            "mean_raw": _finite(s.mean_raw),
                            "success": rec.success,
                        }
                    )
                    + "\n"
                )
        bar.update(len(recs))
    bar.close()
    return len(todo)


def _finite(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)
