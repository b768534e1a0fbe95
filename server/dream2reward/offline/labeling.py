"""`d2r label`: per-step rewards for every episode of a dataset (offline-RL labelling).

    OUT/index.jsonl        one line per episode: id, task, file, steps, valid steps, mean raw,
                           success label (if any)
    OUT/<episode id>.npz   raw, angular, magnitude, log_ratio, normalized, valid, timestamps,
                           grid_step (one entry per input frame); for an episode with env
                           steps (`data.steps`) also step_reward and step_ready (one entry
                           per env step, `offline.step_rewards`, by the RewardSettings' `use`,
                           `between` and `not_ready_reward`)
    OUT/labeller.json      the checkpoint (digest) and settings that made them: a rerun with
                           others is refused (`offline.labeller`, checked by `pending`)

Episodes are scored in shared batches; re-running skips episodes already labelled (each
file is written atomically, the index line after it). `label_batch` and `append_index` are
the one definition of that output: the single-process loop here and the Ray pipeline
(`offline.ray_labeling`) both write through them.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import Dataset, EpisodeRecord
from dream2reward.data.episode import Episode
from dream2reward.foundations.errors import InputError
from dream2reward.model.reward_model import EpisodeInput, RewardModel
from dream2reward.model.scores import EpisodeScores
from dream2reward.offline.labeller import claim, labeller, overridden, planned, stale
from dream2reward.offline.step_rewards import step_rewards
from dream2reward_client.step_reward import RewardSettings

INDEX = "index.jsonl"


def label_dataset(
    model: RewardModel,
    data: str | Path,
    out: str | Path,
    episodes_per_batch: int = 8,
    progress: bool = True,
    settings: RewardSettings | None = None,
) -> int:
    """Label every episode of `data` not yet in OUT/index.jsonl; returns how many. `model`: a
    RewardModel or a BaselineScorer (`baselines.load_scorer`). `settings`: the per-env-step
    reward of episodes with steps (default RewardSettings(): normalized, held between frames).
    DataError if OUT was labelled by another model or settings (`offline.labeller`)."""
    ds, out, settings = Dataset(data), Path(out), settings or RewardSettings()
    todo = pending(
        ds, out, labeller(model.path, model.inference_settings(), settings, model.threads)
    )
    with progress_bar(ds, todo, progress) as bar:
        for b in range(0, len(todo), episodes_per_batch):
            recs = todo[b : b + episodes_per_batch]
            append_index(out, label_batch(model, ds, recs, out, settings))
            bar.update(len(recs))
    return len(todo)


def pending_before_load(
    ds: Dataset,
    out: Path,
    model: str | Path | None,
    inference: dict,
    settings: RewardSettings,
    threads: int,
) -> list[EpisodeRecord]:
    """`pending` for the checkpoint at `model` (None: the embedded default) before it loads,
    so a refusal costs no model load and no cluster: the resume rule on its record
    (`offline.labeller.planned`), and InputError for a normalized per-env-step reward when
    `inference` changes settings its calibration was not made under (RewardModel.load drops
    the calibration then). Both label paths, single-process and Ray, call it."""
    if settings.use == "normalized" and any(r.env_steps for r in ds):
        changed = overridden(model, inference)
        if changed:
            raise InputError(
                f"--set {', '.join(changed)} changes the reward, so the checkpoint's "
                "calibration does not hold and the normalized per-env-step reward is "
                "undefined: pass --step-reward raw, or write the settings into a copy's "
                "config.json and run d2r calibrate on it"
            )
        problem = stale(model)
        if problem:
            raise InputError(f"{problem}; or pass --step-reward raw")
    return pending(ds, out, planned(model, inference, settings, threads))


def pending(ds: Dataset, out: Path, who: dict) -> list[EpisodeRecord]:
    """The records of `ds` with no complete line in OUT/index.jsonl yet, in dataset order (the
    resume rule), for the labeller `who` (`offline.labeller.labeller`; DataError if OUT was
    labelled by another); creates OUT."""
    claim(out, who, INDEX)
    index = out / INDEX
    text = index.read_text() if index.exists() else ""
    if text and not text.endswith("\n"):  # a run killed mid-line: drop the partial line
        text = text[: text.rfind("\n") + 1]
        index.write_text(text)
    done = _ids(text)
    return [r for r in ds if r.id not in done]


def labelled_ids(out: Path) -> set[str]:
    """Episode ids with a complete line in OUT/index.jsonl (a partial last line is not one)."""
    text = (out / INDEX).read_text()
    return _ids(text[: text.rfind("\n") + 1])


def _ids(text: str) -> set[str]:
    return {json.loads(line)["id"] for line in text.splitlines() if line.strip()}


def label_batch(
    model: RewardModel,
    ds: Dataset,
    recs: Sequence[EpisodeRecord],
    out: Path,
    settings: RewardSettings | None = None,
) -> list[str]:
    """Score `recs` in one shared batch, write each OUT/<id>.npz atomically (tmp + replace)
    and return their index lines, in order, for `append_index`."""
    eps = [ds.load(r) for r in recs]
    scores = model.score_episodes(
        [EpisodeInput(e.frames, e.task, timestamps=e.timestamps) for e in eps]
    )
    lines = []
    fam = getattr(getattr(model, "engine", None), "familiarity", None)  # baselines: none
    for rec, ep, s in zip(recs, eps, scores, strict=True):
        tmp = out / f"{rec.id}.tmp.npz"
        s.save(tmp, episode_step_arrays(ep, s, settings or RewardSettings()))
        tmp.replace(out / f"{rec.id}.npz")
        record = {
            "id": rec.id,
            "task": rec.task,
            "file": f"{rec.id}.npz",
            "steps": len(s),
            "valid_steps": int(s.valid.sum()),
            "mean_raw": _finite(s.mean_raw),
            "success": rec.success,
            **({"env_steps": rec.env_steps} if rec.env_steps else {}),
            **(
                {
                    "familiarity": _finite(s.episode_familiarity),
                    "unfamiliar": fam.unfamiliar(s.familiarity),
                }
                if fam is not None
                else {}
            ),
        }
        lines.append(json.dumps(record) + "\n")
    return lines


def episode_step_arrays(ep: Episode, s: EpisodeScores, settings: RewardSettings) -> dict:
    """{step_reward, step_ready} of an episode with env steps, else {}."""
    if ep.steps is None:
        return {}
    values = getattr(s, settings.use)
    if settings.use == "normalized" and s.valid.any() and np.isnan(values[s.valid]).all():
        raise InputError(
            f"episode {ep.id!r}: the model has no calibration for task {ep.task!r} (or was "
            "loaded with inference overrides its calibration was not made under, or the "
            "checkpoint changed since `d2r calibrate`: see the warning above), so the "
            "normalized reward is undefined; label with --step-reward raw, or write the "
            "settings into a copy's config.json and calibrate it first (d2r calibrate)"
        )
    reward, ready = step_rewards(
        s.timestamps,
        values,
        s.valid,
        ep.steps.timestamps,
        settings.between,
        settings.not_ready_reward,
    )
    return {"step_reward": reward, "step_ready": ready}


def append_index(out: Path, lines: Sequence[str]) -> None:
    """Append index lines (after their npz files exist), so a killed run resumes from them."""
    with (out / INDEX).open("a") as f:
        f.writelines(lines)


def progress_bar(ds: Dataset, todo: Sequence[EpisodeRecord], progress: bool = True):
    """A tqdm bar over the whole dataset, starting at the episodes already labelled."""
    from tqdm import tqdm

    done = len(ds) - len(todo)
    return tqdm(total=len(ds), initial=done, desc="label", unit="ep", disable=not progress)


def _finite(x: float) -> float | None:
    return None if not np.isfinite(x) else float(x)
