"""Does a render without shadows and reflections give the served model the same rewards?

Expert (`metaworld.policies`) and uniform-random episodes of three online-SAC tasks, 150 steps,
both renders of the same states at every third env step (the default model's 26.7 Hz grid),
scored by a running `d2r serve`; per episode the frames' correlation, mean |difference| and the
episode means. Also times a frame of the default render at four sizes and of the fast one. One
process per episode and per timing (an earlier try that ran them all in one process scored
the same frames for every episode after the first).

    d2r serve &
    python -m research.fast_render docs/research/fast-render.jsonl
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
import warnings

import numpy as np

TASKS = ("reach-v3", "drawer-close-v3", "button-press-topdown-v3")
FLAGS = ("mjRND_SHADOW", "mjRND_REFLECTION")


def env_for(task: str, size: int = 160, seed: int = 0):
    import gymnasium as gym
    import metaworld  # noqa: F401

    kw = {"render_mode": "rgb_array", "camera_name": "corner", "width": size, "height": size}
    env = gym.make("Meta-World/MT1", env_name=task, seed=seed, max_episode_steps=150, **kw)
    return env, env.unwrapped.mujoco_renderer._get_viewer("rgb_array").scn


def lighting(scene, on: bool) -> None:
    import mujoco

    for flag in FLAGS:
        scene.flags[getattr(mujoco.mjtRndFlag, flag)] = int(on)


def episode(task: str, mode: str, seed: int) -> dict:
    from metaworld.policies import ENV_POLICY_MAP

    from dream2reward.data.metaworld_tasks import INSTRUCTIONS
    from dream2reward_client import RewardClient

    env, scene = env_for(task, seed=100 + seed)
    obs, _ = env.reset(seed=100 + seed)
    policy, rng = ENV_POLICY_MAP[task](), np.random.default_rng(seed)
    frames, won = {True: [], False: []}, False
    for k in range(150):
        if k % 3 == 0:
            for on in (True, False):
                lighting(scene, on)
                frames[on].append(np.flipud(env.render()).copy())
        act = policy.get_action(obs) if mode == "expert" else rng.uniform(-1, 1, 4)
        obs, _, _, _, info = env.step(act)
        won |= bool(info["success"])
    with RewardClient("localhost:50051") as c:
        r = {
            on: np.array(c.score_episode(f, INSTRUCTIONS[task]).raw, float)
            for on, f in frames.items()
        }
    ok = ~np.isnan(r[True]) & ~np.isnan(r[False])
    a, b = r[True][ok], r[False][ok]
    return {
        "task": task, "mode": mode, "seed": seed, "success": won,
        "mean_default": float(a.mean()), "mean_fast": float(b.mean()),
        "corr": float(np.corrcoef(a, b)[0, 1]), "mad": float(np.abs(a - b).mean()),
    }  # fmt: skip


def timing(size: int, on: bool) -> dict:
    """ms a frame (mean of 10) of one render at one size."""
    env, scene = env_for("reach-v3", size)
    env.reset(seed=0)
    lighting(scene, on)
    env.render()
    t = time.perf_counter()
    for _ in range(10):
        env.render()
    return {
        "render": "default" if on else "fast",
        "size": size,
        "ms": (time.perf_counter() - t) * 100,
    }


def main() -> None:
    warnings.filterwarnings("ignore")
    if sys.argv[1] == "--one":
        if sys.argv[2] == "timing":
            row = timing(int(sys.argv[3]), sys.argv[4] == "default")
        else:
            row = episode(*sys.argv[2:4], int(sys.argv[4]))
        print(json.dumps(row))
        return
    env = {**os.environ, "MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}
    one = [sys.executable, "-m", "research.fast_render", "--one"]
    sizes = [(64, "default"), (112, "default"), (160, "default"), (224, "default"), (160, "fast")]
    jobs = [["timing", str(n), how] for n, how in sizes] + [
        [t, m, str(s)] for t in TASKS for m in ("expert", "random") for s in (0, 1)
    ]
    with open(sys.argv[1], "w") as f:
        for job in jobs:
            done = subprocess.run(one + job, capture_output=True, text=True, env=env, check=True)
            line = done.stdout.strip().splitlines()[-1]
            print(line, flush=True)
            f.write(line + "\n")


if __name__ == "__main__":
    main()
