"""Dream2Reward rewards for a gymnasium `AsyncVectorEnv`: each Meta-World env renders its own
grid frames in its own worker process, the parent scores the N frames of a step in one round.

    d2r serve &                                   # the embedded default model on :50051
    python examples/async_vector_env.py --target localhost:50051

gRPC's threads and `fork` do not mix: after a client has run in this process, a forked worker
can hang in a lock those threads held. So the workers are started with `context="spawn"`, and
the env factory is a module-level function (spawn pickles it by name) behind the
`if __name__ == "__main__"` guard (a spawned worker imports this file again).
"""

from __future__ import annotations

import argparse
from functools import partial

import numpy as np


def make_env(task: str, fps: float, size: int):
    """One Meta-World env that renders only the model's grid frames (runs in a worker)."""
    import gymnasium as gym
    import metaworld  # noqa: F401 - registers the envs

    from dream2reward_client.camera import GridCamera

    view = {"camera_name": "corner", "width": size, "height": size}  # the training camera
    env = gym.make("Meta-World/MT1", env_name=task, render_mode="rgb_array", **view)
    return GridCamera(env, fps)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--target", default="localhost:50051")
    p.add_argument("--task", default="door-open-v3")
    p.add_argument("--instruction", default="open the door with a revolving joint")
    p.add_argument("--envs", type=int, default=2)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--size", type=int, default=224)
    args = p.parse_args()

    from gymnasium.vector import AsyncVectorEnv

    from dream2reward_client import RewardClient
    from dream2reward_client.vector import Dream2RewardVectorWrapper

    with RewardClient(args.target) as client:
        fps = client.info().fps  # the grid the workers render on
    factory = partial(make_env, args.task, fps, args.size)
    envs = AsyncVectorEnv([factory] * args.envs, context="spawn")
    envs = Dream2RewardVectorWrapper(envs, args.target, args.instruction, use="raw")
    envs.reset(seed=0)
    ready = 0
    for _ in range(args.steps):
        _, rewards, _, _, infos = envs.step(envs.action_space.sample())
        ready += int(infos["d2r"]["ready"].all())
    envs.close()
    print(
        f"{args.envs} spawn workers, {args.steps} steps: rewards ready on {ready} steps, last "
        f"{np.round(rewards, 3)}"
    )


if __name__ == "__main__":
    main()
