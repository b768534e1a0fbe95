"""The evaluation environment of a Meta-World dataset, as a spec a dataset file can carry.

Offline-RL datasets name the environment a policy is evaluated in (Minari's `eval_env`,
recovered with `dataset.recover_environment(eval_env=True)`). Meta-World registers
`Meta-World/MT1` with a lambda entry point, which gymnasium cannot serialise, so the spec
written here points at `make` below by its import path: `gym.make(spec)` builds Meta-World's
MT1 env of the task on any machine with dream2reward and metaworld installed.

Held-out configurations: configuration seed s of a dataset is one task of `MT1(env, seed=s //
50)` (data.metaworld.configuration), so the evaluation env samples the configurations of
`MT1(env, seed=S)`, S = EVAL_SEED_OFFSET past the data's highest MT1 seed, none of which the
dataset used. Its episodes last the dataset's `fixed` protocol length (an RL horizon), or
Meta-World's own 500 steps when the dataset has only `short` episodes.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

from dream2reward.data.metaworld import HORIZON, configuration

ENTRY_POINT = "dream2reward.data.metaworld_env:make"
SPEC_ID = "dream2reward/MetaWorldMT1-v0"
EVAL_SEED_OFFSET = 10  # MT1 seeds from the data's highest to the evaluation env's
REQUIREMENT = "metaworld>=3.0"  # as the `sim` extra: the v3 envs and MT1's sampling


def make(env_name: str, seed: int, **kwargs: Any):
    """Meta-World's MT1 env of task `env_name` over the configurations of `MT1(env_name,
    seed=seed)` (a gymnasium entry point; kwargs such as render_mode go to Meta-World)."""
    import metaworld

    return metaworld.make_mt_envs(env_name, seed=seed, **kwargs)


def eval_env_spec(records: Iterable[Any]):
    """The gymnasium EnvSpec that evaluates policies learned from `records`: the records of
    one Meta-World task from `d2r data metaworld` (which carry `env` and `seed`). None when
    they are of several tasks (no single env) or from before the generator recorded seeds."""
    from gymnasium.envs.registration import EnvSpec

    envs, mt1_seeds, fixed = set(), [], []
    for rec in records:
        env, seed = getattr(rec, "env", None), getattr(rec, "seed", None)
        if not isinstance(env, str) or not isinstance(seed, int):
            return None
        envs.add(env)
        mt1_seeds.append(configuration(seed)[0])
        if getattr(rec, "protocol", None) == "fixed" and rec.env_steps:
            fixed.append(rec.env_steps)
    if len(envs) != 1:
        return None
    return EnvSpec(
        id=SPEC_ID,
        entry_point=ENTRY_POINT,
        max_episode_steps=max(fixed, default=HORIZON),
        kwargs={"env_name": envs.pop(), "seed": max(mt1_seeds) + EVAL_SEED_OFFSET},
    )
