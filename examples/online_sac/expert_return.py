"""The returns a scripted expert (`metaworld.policies`) gets from the same reward pipeline as a
run: a reference line for run.py's curves. The expert drives the same envs (`run.make_env`, its
seed's configurations, `GridCamera` and `RewardVecEnv` for d2r), so its Dream2Reward return is
what the agent's return would be if it acted as the demonstrations do.

    d2r serve &
    python examples/online_sac/expert_return.py --task reach-v3 --episodes 10

Prints one JSON line: the mean per-episode return of its reward (d2r), Meta-World's shaped
return and the success rate, with every episode's values.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from episodes import Tally


def policy_for(task: str):
    from metaworld.policies import ENV_POLICY_MAP

    return ENV_POLICY_MAP[task]()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--task", default="reach-v3")
    p.add_argument("--episodes", type=int, default=10, help="episodes, over 2 envs")
    p.add_argument("--target", default="localhost:50051")
    p.add_argument("--use", choices=("normalized", "raw"), default="normalized")
    p.add_argument("--horizon", type=int, default=150)
    p.add_argument("--size", type=int, default=160)
    p.add_argument("--fast-render", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    import run

    args.envs, args.reward = 2, "d2r"
    venv, _ = run.build_env(args)
    policy = policy_for(args.task)
    obs, tally, rows = venv.reset(), Tally(2), []
    while len(rows) < args.episodes:
        obs, reward, dones, infos = venv.step(np.stack([policy.get_action(o) for o in obs]))
        rows += tally.step(reward, infos, dones)
    venv.close()
    rows = rows[: args.episodes]
    out = {
        "task": args.task,
        "use": args.use,
        "fast_render": args.fast_render,
        "episodes": len(rows),
        "return": float(np.mean([r["return"] for r in rows])),
        "env_return": float(np.mean([r["env_return"] for r in rows])),
        "success": float(np.mean([r["success"] for r in rows])),
        "each": [{k: round(float(v), 3) for k, v in r.items()} for r in rows],
    }
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
