"""Env steps per second for N envs rewarded by a running server: N serial `Dream2RewardWrapper`s
(one blocking round trip per env and grid frame) against one `Dream2RewardVectorWrapper` (the N
frames of a step in one concurrent round).

The env is synthetic and cheap (a moving pattern, precomputed, at the model's input size),
so the figure is the reward's cost, not rendering's. `--steps-per-grid 1` runs the env at the
grid rate (every step scored: the worst case); 3 is Meta-World's 80 Hz on the 26.7 fps grid.
Serial and vectorised runs alternate `--pairs` times per N; the table gives the medians (a
shared machine drifts).

    python -m dream2reward.benchmarks.vector_env --target localhost:50051 --envs 1 4 16
"""

from __future__ import annotations

import argparse
import json
import time
import typing

import gymnasium as gym
import numpy as np

from dream2reward_client import RewardClient
from dream2reward_client.camera import GridCamera
from dream2reward_client.gym import Dream2RewardWrapper
from dream2reward_client.vector import Dream2RewardVectorWrapper

TASK = "open the door with a revolving joint"


class Pattern(gym.Env):
    """A square sliding over a textured background; render is an array lookup."""

    metadata: typing.ClassVar[dict] = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"
    observation_space = gym.spaces.Discrete(1)
    action_space = gym.spaces.Discrete(1)

    def __init__(self, dt: float, size: int, seed: int, frames: int = 64):
        self.dt, self.t = dt, 0
        rng = np.random.default_rng(seed)
        bg = rng.integers(0, 120, (size, size, 3), dtype=np.uint8)
        self.frames = np.repeat(bg[None], frames, axis=0)
        s = size // 6
        for i in range(frames):
            x = (i * size // frames) % (size - s)
            self.frames[i, size // 3 : size // 3 + s, x : x + s] = (220, 60, 30)

    def reset(self, seed=None, options=None):
        self.t = 0
        return 0, {}

    def step(self, action):
        self.t += 1
        return 0, 0.0, False, False, {}

    def render(self):
        return self.frames[self.t % len(self.frames)]


def serial(target: str, n: int, steps: int, dt: float, size: int, fps: float) -> float:
    """Env steps/s of n Dream2RewardWrappers stepped one after another."""
    with RewardClient(target) as client:
        envs = [
            Dream2RewardWrapper(Pattern(dt, size, i), client, TASK, use="raw", expect=None)
            for i in range(n)
        ]
        for e in envs:
            e.reset()
        t0 = time.perf_counter()
        for _ in range(steps):
            for e in envs:
                e.step(0)
        took = time.perf_counter() - t0
        for e in envs:
            e.close()
    return n * steps / took


def vectorised(target: str, n: int, steps: int, dt: float, size: int, fps: float) -> float:
    """Env steps/s of one Dream2RewardVectorWrapper over n envs."""
    makers = [lambda i=i: GridCamera(Pattern(dt, size, i), fps) for i in range(n)]
    envs = Dream2RewardVectorWrapper(
        gym.vector.SyncVectorEnv(makers), target, TASK, use="raw", expect=None
    )
    envs.reset()
    actions = np.zeros(n, int)
    t0 = time.perf_counter()
    for _ in range(steps):
        envs.step(actions)
    took = time.perf_counter() - t0
    envs.close()
    return n * steps / took


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", default="localhost:50051")
    p.add_argument("--envs", type=int, nargs="+", default=[1, 4, 16])
    p.add_argument("--steps", type=int, default=60, help="vector steps per measurement")
    p.add_argument("--steps-per-grid", type=int, default=1, help="env steps per grid step")
    p.add_argument("--size", type=int, default=0, help="frame side (default: the model's)")
    p.add_argument("--pairs", type=int, default=1, help="serial/vectorised pairs per N")
    p.add_argument("--json", help="write the results here too")
    a = p.parse_args(argv)
    with RewardClient(a.target) as c:
        info = c.info()
    fps, size = info.fps, a.size or info.input_size
    dt = 1.0 / (fps * a.steps_per_grid)
    print(f"{info.model_version}, {size} px frames, {a.steps_per_grid} env step(s) a grid step")
    print("envs  serial steps/s  vectorised steps/s  speed-up")
    rows = []
    for n in a.envs:
        runs = [
            (serial(*args), vectorised(*args))
            for args in [(a.target, n, a.steps, dt, size, fps)] * a.pairs
        ]
        s, v = (float(np.median(x)) for x in zip(*runs, strict=True))
        rows.append({"envs": n, "serial": s, "vectorised": v, "runs": runs})
        print(f"{n:4d}  {s:14.1f}  {v:18.1f}  {v / s:7.2f}x", flush=True)
    if a.json:
        with open(a.json, "w") as f:
            json.dump(
                {
                    "model": info.model_version,
                    "size": size,
                    "steps_per_grid": a.steps_per_grid,
                    "steps": a.steps,
                    "rows": rows,
                },
                f,
                indent=1,
            )


if __name__ == "__main__":
    main()
