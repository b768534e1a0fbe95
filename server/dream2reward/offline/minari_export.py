"""Relabelled datasets as Minari datasets (`d2r label --minari ID`), for offline RL libraries.

Every labelled episode that has env steps (`data.steps`) becomes one Minari episode: its
observations and actions as recorded, `rewards` = the Dream2Reward step reward of the labels
(`step_reward`, see `offline.labeling`), its terminations and truncations, and `infos` with
`success` (the env's flag, when recorded) and `d2r_ready` (False on the first steps, before
the model has a reward). Episodes without steps (videos) have no actions and are left out,
and the count says so.

Written under Minari's dataset root (`MINARI_DATASETS_PATH`, default ~/.minari/datasets);
`minari.load_dataset(ID)` reads it back (the `dream2reward[minari]` extra). A dataset of one
Meta-World task from `d2r data metaworld` also names its evaluation env, on configurations
the data did not use (data.metaworld_env): `recover_environment(eval_env=True)` builds it.
"""

from __future__ import annotations

import re
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dream2reward.data.dataset import Dataset, EpisodeRecord
from dream2reward.foundations.errors import D2RError, DataError, MissingExtraError
from dream2reward.offline.labeling import INDEX, labelled_ids


@dataclass(frozen=True)
class MinariExport:
    dataset_id: str
    path: Path
    episodes: int
    skipped: int  # labelled episodes without env steps
    eval_env: Any  # the gymnasium EnvSpec `recover_environment(eval_env=True)` builds, or None


def export_minari(
    data: str | Path,
    labels: str | Path,
    dataset_id: str,
    keep: Callable[[EpisodeRecord], bool] | None = None,
    description: str | None = None,
) -> MinariExport:
    """Write the labelled episodes of `data` (labels in `labels`, from `d2r label`) as the
    Minari dataset `dataset_id`; `keep` selects episodes (default: all with steps)."""
    minari, spaces = _import_minari()
    from minari.data_collector import EpisodeBuffer

    from dream2reward.data.metaworld_env import eval_env_spec

    ds, labels = Dataset(data), Path(labels)
    labelled = _labelled_ids(labels)
    buffers, skipped, tasks, kept = [], 0, set(), []
    for rec in ds:
        if rec.id not in labelled or (keep is not None and not keep(rec)):
            continue
        if not rec.env_steps:
            skipped += 1
            continue
        steps = ds.load(rec).steps
        with np.load(labels / f"{rec.id}.npz", allow_pickle=False) as z:
            if "step_reward" not in z:
                raise DataError(labels / f"{rec.id}.npz", "no step_reward: relabel with d2r label")
            reward, ready = z["step_reward"], z["step_ready"]
        success = steps.success if steps.success is not None else np.zeros(len(steps), bool)
        buffers.append(
            EpisodeBuffer(
                id=len(buffers),
                observations=steps.observations,
                actions=steps.actions,
                rewards=reward,
                terminations=steps.terminations,
                truncations=steps.truncations,
                infos={  # one entry per observation: the reset's, then each step's
                    "success": np.concatenate([[False], success]),
                    "d2r_ready": np.concatenate([[False], ready]),
                },
            )
        )
        tasks.add(rec.task)
        kept.append(rec)
    if not buffers:
        raise D2RError(
            f"no labelled episode of {ds.root} has env steps (observations and actions), so "
            "there is nothing for an offline-RL dataset; record steps (d2r data metaworld "
            "does) or import a dataset that has them"
        )
    with warnings.catch_warnings():  # Minari asks for an author e-mail and code link we lack
        warnings.simplefilter("ignore", UserWarning)
        env = eval_env_spec(kept)
        out = _create(minari, spaces, dataset_id, buffers, description, tasks, env)
    return MinariExport(dataset_id, Path(out.spec.data_path), len(buffers), skipped, env)


def _create(minari, spaces, dataset_id, buffers, description, tasks, eval_env):
    from dream2reward.data.metaworld_env import REQUIREMENT

    obs = buffers[0].observations
    return minari.create_dataset_from_buffers(
        dataset_id,
        buffers,
        eval_env=eval_env,
        requirements=["dream2reward", REQUIREMENT] if eval_env else None,
        observation_space=spaces.Box(-np.inf, np.inf, obs.shape[1:], obs.dtype),
        action_space=_action_space(spaces, np.concatenate([b.actions for b in buffers])),
        algorithm_name="dream2reward relabelling",
        author="Dream2Reward (d2r label)",
        description=description or f"Dream2Reward step rewards for: {', '.join(sorted(tasks))}",
    )


def export_minari_datasets(data: str | Path, labels: str | Path, dataset_id: str):
    """`export_minari` of the whole dataset, or, with `{task}` in `dataset_id`, of each task
    (its text as a slug: "open the door" -> open-the-door), in task order."""
    if "{task}" not in dataset_id:
        return [export_minari(data, labels, dataset_id)]
    return [
        export_minari(
            data, labels, dataset_id.format(task=slug(t)), keep=lambda r, t=t: r.task == t
        )
        for t in Dataset(data).tasks
    ]


def slug(task: str) -> str:
    """A task text as a Minari dataset-name part: lower case, runs of other characters -> '-'."""
    return re.sub(r"[^a-z0-9]+", "-", task.lower()).strip("-") or "task"


def _action_space(spaces, actions: np.ndarray):
    """[-1, 1] boxes when every action lies in them (Meta-World, most normalised robot
    datasets), else unbounded."""
    bound = 1.0 if np.all(np.abs(actions) <= 1.0) else np.inf
    return spaces.Box(-bound, bound, actions.shape[1:], actions.dtype)


def _labelled_ids(labels: Path) -> set[str]:
    index = labels / INDEX
    if not index.is_file():
        raise DataError(index, "no labels here: run d2r label first")
    return labelled_ids(labels)


def _import_minari():
    try:
        import minari
        from gymnasium import spaces
    except ImportError:
        raise MissingExtraError.needs("Minari export needs Minari", "minari") from None
    return minari, spaces
