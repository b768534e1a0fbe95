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


def policy_for(task: str):
    from metaworld import policies

    name = "Sawyer" + "".join(w.capitalize() for w in task.split("-")[:-1]) + "V3Policy"
    return getattr(policies, name)()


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
    obs = venv.reset()
    ret, env_ret, won = np.zeros(2), np.zeros(2), np.zeros(2, bool)
    rows: list[dict] = []
    while len(rows) < args.episodes:
        actions = np.stack([policy.get_action(o) for o in obs])
        obs, reward, dones, infos = venv.step(actions)
        ret += reward
        for i, info in enumerate(infos):
            env_ret[i] += info["env_reward"]
            won[i] |= bool(info.get("success", 0.0))
            if dones[i]:
                rows.append({"return": ret[i], "env_return": env_ret[i], "success": bool(won[i])})
                ret[i], env_ret[i], won[i] = 0.0, 0.0, False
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
