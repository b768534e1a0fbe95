"""The evaluation environment of a Meta-World dataset, as a spec a dataset file can carry.

Offline-RL datasets name the environment a policy is evaluated in (Minari's `eval_env`,
recovered with `dataset.recover_environment(eval_env=True)`). Meta-World registers
`Meta-World/MT1` with a lambda entry point, which gymnasium cannot serialise, so the spec
written here points at `make` below by its import path, and `gym.make(spec)` builds the same
`Meta-World/MT1` env on any machine with dream2reward and metaworld installed.

Held-out configurations: a dataset's configuration seed s is task s % 50 of
`MT1(env, seed=s // 50)` (see data.metaworld), so the evaluation env draws from
`MT1(env, seed=S)` with S = EVAL_SEED_OFFSET past the highest MT1 seed of the data, whose
configurations no episode of the dataset used (`examples/offline_rl` evaluates the same way:
its data used MT1 seed 180, its policies are scored on 190).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from typing import Any

ENTRY_POINT = "dream2reward.data.metaworld_env:make"
SPEC_ID = "dream2reward/MetaWorldMT1-v0"
EVAL_SEED_OFFSET = 10  # MT1 seeds between the data's highest and the evaluation env's
SOURCE = re.compile(r"metaworld/([\w-]+-v\d+)/")


def make(env_name: str, seed: int, **kwargs: Any):
    """Meta-World's `MT1` env of task `env_name` over the configurations of
    `MT1(env_name, seed=seed)` (gymnasium entry point; kwargs go to Meta-World)."""
    import gymnasium as gym
    import metaworld  # noqa: F401 - registers Meta-World/MT1

    return gym.make("Meta-World/MT1", env_name=env_name, seed=seed, **kwargs)


def eval_env_spec(records: Iterable[Any]):
    """The gymnasium EnvSpec that evaluates policies learned from `records` (dataset records
    of `d2r data metaworld`, which carry `source` and `seed`): one task's MT1 env on held-out
    configurations, episodes as long as the longest recorded one. None when the records are
    not all of one Meta-World task with known seeds (several tasks have no single env)."""
    from gymnasium.envs.registration import EnvSpec

    envs, mt1_seeds, steps = set(), [], 0
    for rec in records:
        m, seed = SOURCE.match(rec.source or ""), getattr(rec, "seed", None)
        if m is None or not isinstance(seed, int):
            return None
        envs.add(m[1])
        mt1_seeds.append(seed // 50)
        steps = max(steps, rec.env_steps or 0)
    if len(envs) != 1 or not steps:
        return None
    return EnvSpec(
        id=SPEC_ID,
        entry_point=ENTRY_POINT,
        max_episode_steps=min(steps, 500),  # Meta-World's own horizon is 500
        kwargs={"env_name": envs.pop(), "seed": max(mt1_seeds) + EVAL_SEED_OFFSET},
    )
