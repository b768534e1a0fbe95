"""Offline RL on Meta-World with relabelled rewards: the downstream proof (README, "Offline RL").

For each task, the same IQL (TorchRL) is trained on the same transitions (states and actions
of expert, noisy and failed rollouts) with each reward, and compared with behaviour cloning:

    d2r       Dream2Reward's normalised step reward, as served (`d2r label --minari
              .../{task}/d2r-v0`)
    paper     the paper's reward alone: the served model with progress_weight=0, raw
              (`d2r label --set progress_weight=0 --step-reward raw --minari .../paper-v0`)
    heads     the served model's progress heads alone: p_t of every frame as the reward
              (`heads_labels.py` from the d2r labels, `.../heads-v0`)
    progress  the old progress-regression baseline's predicted progress (`.../progress-v0`;
              not in the default methods)
    sparse    the env's success flag after each step (infos["success"], no model at all)
    bc        behaviour cloning on every action (no reward)
    X-top     filtered behaviour cloning (%BC): BC on the top 25 % of episodes ranked by their
              return under reward X (d2r, paper, heads, progress, sparse): how well each
              reward ranks them
    success-top  BC on the top 25 % with every successful episode first (then by success
              steps): the ranking's true upper bound, which sparse-top (success steps alone)
              is not where failures hold the flag for a few steps

The policies act on states only; frames were used only for the rewards. Each is evaluated on
held-out task configurations by the benchmark's rule, success if the flag was set at any
step, at checkpoints during training (the learning curves) and at the end. Every training
seed k has its own evaluation configurations: those of `MT1(task, S + k)`, where S is the MT1
seed of the evaluation env the data's Minari export names (`recover_environment(eval_env=True)`,
past every MT1 seed the data used), so the spread over seeds includes the configurations'.
Results go to OUT/results.jsonl (one line per task, method, seed and checkpoint; a rerun
skips what is there), OUT/summary.md and OUT/curves.png.

    python examples/offline_rl/run.py --minari mw-offline --out runs/rl-offline
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import signal
import sys
import warnings
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from iql import TrainConfig, Transitions, train

TASKS = ("door-open-v3", "drawer-open-v3", "window-open-v3")
REWARDS = ("d2r", "paper", "heads", "progress")  # Minari datasets .../{task}/{reward}-v0
METHODS = (
    "d2r", "paper", "heads", "sparse", "bc",
    "d2r-top", "paper-top", "heads-top", "sparse-top", "success-top",
)  # fmt: skip
TOP = 0.25  # filtered BC keeps this share of the episodes, ranked by each reward's return


def load_task(prefix: str, task: str, methods: tuple[str, ...] = METHODS) -> dict[str, Transitions]:
    """The task's transitions under each reward `methods` need (the Minari datasets that
    `d2r label` and heads_labels.py wrote: the same episodes, only the rewards differ)."""
    import minari

    from dream2reward.data.metaworld_tasks import INSTRUCTIONS
    from dream2reward.offline.minari_export import slug

    name = slug(INSTRUCTIONS[task])
    need = [r for r in REWARDS if r == "d2r" or any(m.split("-")[0] == r for m in methods)]
    eps = {r: list(minari.load_dataset(f"{prefix}/{name}/{r}-v0").iterate_episodes()) for r in need}
    d2r = eps["d2r"]
    for r in need[1:]:
        for a, b in zip(d2r, eps[r], strict=True):
            assert np.array_equal(a.actions, b.actions) and np.array_equal(
                a.observations, b.observations
            ), f"{prefix}/{name}/{r}-v0 holds other episodes than d2r-v0"

    def cat(eps, f):
        return np.concatenate([f(e) for e in eps])

    base = {
        "episode": cat(enumerate(d2r), lambda ie: np.full(len(ie[1].actions), ie[0])),
        "obs": cat(d2r, lambda e: e.observations[:-1]),
        "action": cat(d2r, lambda e: e.actions),
        "next_obs": cat(d2r, lambda e: e.observations[1:]),
        "terminated": cat(d2r, lambda e: e.terminations),
    }
    rewards = {r: cat(eps[r], lambda e: e.rewards) for r in need}
    rewards["sparse"] = cat(d2r, lambda e: e.infos["success"][1:].astype(np.float64))
    rewards["bc"] = rewards["sparse"]  # unused by BC
    out = {m: Transitions(reward=r, **base) for m, r in rewards.items()}
    for m in [*need, "sparse"]:  # filtered BC (%BC): the top episodes by return
        out[f"{m}-top"] = top_episodes(out[m], TOP)
    won = np.array([bool(e.infos["success"].any()) for e in d2r])
    out["success-top"] = top_episodes(out["sparse"], TOP, first=won)
    return out


def top_episodes(
    data: Transitions, fraction: float, first: np.ndarray | None = None
) -> Transitions:
    """The transitions of the `fraction` of episodes with the highest return under `reward`;
    with `first` (one bool per episode), the episodes where it is True rank above all others
    (then by return)."""
    returns = np.bincount(data.episode, weights=data.reward)
    order = np.argsort(-returns, kind="stable")
    if first is not None:
        order = order[np.argsort(~first[order], kind="stable")]
    keep = order[: max(1, round(fraction * len(returns)))]
    rows = np.isin(data.episode, keep)
    return Transitions(**{k: getattr(data, k)[rows] for k in data.__dataclass_fields__})


def data_stats(prefix: str, task: str) -> dict:
    """Episodes, transitions and the share of successful episodes in a task's data."""
    d = load_task(prefix, task, ("sparse",))["sparse"]
    import minari

    from dream2reward.data.metaworld_tasks import INSTRUCTIONS
    from dream2reward.offline.minari_export import slug

    eps = list(
        minari.load_dataset(f"{prefix}/{slug(INSTRUCTIONS[task])}/d2r-v0").iterate_episodes()
    )
    won = [bool(e.infos["success"].any()) for e in eps]
    return {"episodes": len(eps), "transitions": len(d.obs), "successful": float(np.mean(won))}


def eval_protocol(prefix: str, task: str) -> dict[str, int]:
    """The MT1 configuration seed and horizon of the evaluation env the task's Minari export
    names (`d2r label --minari`; rule in dream2reward.data.metaworld_env.eval_env_spec), read
    from the dataset's metadata (what `recover_environment(eval_env=True)` would build)."""
    import minari
    from gymnasium.envs.registration import EnvSpec

    from dream2reward.data.metaworld_env import SPEC_ID
    from dream2reward.data.metaworld_tasks import INSTRUCTIONS
    from dream2reward.offline.minari_export import slug

    name = f"{prefix}/{slug(INSTRUCTIONS[task])}/d2r-v0"
    raw = minari.load_dataset(name).storage.metadata.get("eval_env_spec")
    spec = EnvSpec.from_json(raw) if isinstance(raw, str) else None
    if spec is None or spec.id != SPEC_ID or not isinstance(spec.kwargs.get("seed"), int):
        raise SystemExit(
            f"{name} names no Meta-World evaluation env (exported before they were recorded, "
            "or not from `d2r data metaworld`): relabel it with this version's "
            "`d2r label --minari`"
        )
    return {"mt1_seed": spec.kwargs["seed"], "horizon": spec.max_episode_steps}


def eval_mt1_seed(protocol: dict[str, int], seed: int) -> int:
    """The MT1 seed whose configurations evaluate training seed `seed`: each seed its own,
    all past the MT1 seeds the data used (the export's evaluation seed is past them all)."""
    return protocol["mt1_seed"] + seed


def success_rate(policy, task: str, episodes: int, mt1_seed: int, horizon: int) -> float:
    """Fraction of the first `episodes` configurations of `MT1(task, mt1_seed)` the policy
    solves within `horizon` env steps."""
    import metaworld
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = ALL_V3_ENVIRONMENTS[task]()
    configs = metaworld.MT1(task, seed=mt1_seed).train_tasks[:episodes]
    wins = 0
    for cfg in configs:
        env.set_task(cfg)
        obs, _ = env.reset()
        for _ in range(horizon):
            obs, _, _, _, info = env.step(policy(obs))
            if info["success"]:
                wins += 1
                break
    env.close()
    return wins / len(configs)


def run_one(job: tuple) -> list[dict]:
    """Train one (task, method, seed), evaluating at checkpoints; returns result rows."""
    prefix, task, method, seed, cfg, every, curve_eps, final_eps, protocol = job
    import torch

    torch.set_num_threads(1)
    warnings.filterwarnings("ignore")
    data = load_task(prefix, task, (method,))[method]
    rows = []
    mt1_seed = eval_mt1_seed(protocol, seed)

    def evaluate(step, policy):
        n = final_eps if step == cfg.steps else curve_eps
        row = {"task": task, "method": method, "seed": seed, "step": step, "episodes": n}
        row["mt1_seed"] = mt1_seed
        rows.append(
            {**row, "success": success_rate(policy, task, n, mt1_seed, protocol["horizon"])}
        )

    algo = "bc" if method == "bc" or method.endswith("-top") else "iql"
    train(data, algo, seed, cfg, every, evaluate)
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--minari", default="mw-offline", help="Minari namespace of the datasets")
    p.add_argument("--tasks", default=",".join(TASKS), help="comma-separated Meta-World envs")
    p.add_argument(
        "--methods",
        default=",".join(METHODS),
        help="comma-separated, of " + ",".join(METHODS) + ",progress,progress-top",
    )
    p.add_argument("--seeds", type=int, default=5, help="training seeds per task and method")
    p.add_argument("--steps", type=int, default=5000, help="gradient steps per run")
    p.add_argument("--every", type=int, default=1000, help="gradient steps between curve points")
    p.add_argument("--curve-episodes", type=int, default=10, help="eval episodes per curve point")
    p.add_argument("--eval-episodes", type=int, default=20, help="eval episodes at the end")
    p.add_argument("--workers", type=int, default=2, help="parallel runs (one thread each)")
    p.add_argument("--out", type=Path, required=True, help="results.jsonl, summary.md, curves.png")
    args = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    args.out.mkdir(parents=True, exist_ok=True)
    results = args.out / "results.jsonl"
    done = set()
    if results.exists():
        done = {(r["task"], r["method"], r["seed"]) for r in map(json.loads, results.open())}
    tasks = args.tasks.split(",")
    protocols = {t: eval_protocol(args.minari, t) for t in tasks}
    stats = {t: {**data_stats(args.minari, t), "eval_env": protocols[t]} for t in tasks}
    (args.out / "data.json").write_text(json.dumps(stats, indent=1) + "\n")
    cfg = TrainConfig(steps=args.steps)
    jobs = [
        (
            args.minari,
            t,
            m,
            s,
            cfg,
            args.every,
            args.curve_episodes,
            args.eval_episodes,
            protocols[t],
        )
        for t in tasks
        for s in range(args.seeds)
        for m in args.methods.split(",")
        if (t, m, s) not in done
    ]
    from tqdm import tqdm

    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))  # `kill` runs the pool's cleanup
    with (
        ProcessPoolExecutor(args.workers, initializer=die_with_parent) as pool,
        results.open("a") as f,
    ):
        for rows in tqdm(pool.map(run_one, jobs), total=len(jobs), desc="runs", unit="run"):
            f.writelines(json.dumps(r) + "\n" for r in rows)
            f.flush()
    from report import write_report

    write_report(args.out)
    return 0


def die_with_parent() -> None:
    """Pool initializer: on Linux, the kernel sends this worker SIGTERM when the run's main
    process exits, however it ends (Ctrl-C, `kill`, or SIGKILL), so no worker is left over
    to finish its job unseen."""
    if sys.platform.startswith("linux"):
        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


if __name__ == "__main__":
    raise SystemExit(main())
