"""Online RL through the vectorised wrapper: SAC (Stable-Baselines3) on a Meta-World task with
Dream2Reward's normalised reward from a running `d2r serve` (README, "Online SAC").

N Meta-World envs in SubprocVecEnv workers, each wrapped in `GridCamera` (renders only the
grid frames), under `RewardVecEnv` (the N frames of a step scored in one concurrent round).
The agent sees only Dream2Reward's reward; the env's success flag is logged, never used.
Two timers around the reward wrapper split the wall time into env (physics + rendering),
reward (the round trip to the server) and the rest (SAC's updates).

    d2r serve &                                  # the embedded default model on :50051
    python examples/online_sac/run.py --target localhost:50051 --out docs/rl/online

Writes OUT/episodes.jsonl (one line per finished episode), OUT/summary.json, OUT/curve.png.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper


class StepTimer(VecEnvWrapper):
    """Seconds spent in the wrapped VecEnv's reset and step_wait."""

    def __init__(self, venv):
        super().__init__(venv)
        self.seconds = 0.0

    def reset(self):
        t = time.perf_counter()
        out = self.venv.reset()
        self.seconds += time.perf_counter() - t
        return out

    def step_wait(self):
        t = time.perf_counter()
        out = self.venv.step_wait()
        self.seconds += time.perf_counter() - t
        return out


def make_env(task: str, size: int, horizon: int):
    import gymnasium as gym
    import metaworld  # noqa: F401 - registers the envs

    return gym.make(
        "Meta-World/MT1",
        env_name=task,
        render_mode="rgb_array",
        camera_name="corner",
        width=size,
        height=size,
        max_episode_steps=horizon,
    )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--target", default="localhost:50051", help="the d2r serve address")
    p.add_argument("--task", default="reach-v3", help="Meta-World env name")
    p.add_argument("--envs", type=int, default=2, help="parallel envs (SubprocVecEnv)")
    p.add_argument("--steps", type=int, default=10_000, help="env steps, summed over the envs")
    p.add_argument("--horizon", type=int, default=150, help="env steps per episode")
    p.add_argument("--size", type=int, default=160, help="render size, pixels (square)")
    p.add_argument("--learning-starts", type=int, default=1000, help="random steps first")
    p.add_argument("--seed", type=int, default=0, help="SAC and env seed")
    p.add_argument(
        "--out", type=Path, required=True, help="episodes.jsonl, summary.json, curve.png"
    )
    args = p.parse_args(argv)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.vec_env import SubprocVecEnv

    from dream2reward.data.metaworld_tasks import INSTRUCTIONS
    from dream2reward_client import RewardClient
    from dream2reward_client.camera import GridCamera
    from dream2reward_client.sb3 import RewardVecEnv

    torch.set_num_threads(1)  # SAC's small networks; the cores go to the envs and the server
    with RewardClient(args.target) as c:
        fps = c.info().fps
    venv = make_vec_env(
        make_env,
        n_envs=args.envs,
        seed=args.seed,
        env_kwargs={"task": args.task, "size": args.size, "horizon": args.horizon},
        wrapper_class=GridCamera,
        wrapper_kwargs={"fps": fps},
        vec_env_cls=SubprocVecEnv,
    )
    env_timer = StepTimer(venv)
    total_timer = StepTimer(RewardVecEnv(env_timer, args.target, INSTRUCTIONS[args.task]))
    args.out.mkdir(parents=True, exist_ok=True)
    log = (args.out / "episodes.jsonl").open("w")

    class Episodes(BaseCallback):
        """One line per finished episode: its Dream2Reward return and the env's success."""

        def _on_training_start(self) -> None:
            self.ret = np.zeros(args.envs)
            self.env_ret = np.zeros(args.envs)
            self.won = np.zeros(args.envs, bool)

        def _on_step(self) -> bool:
            self.ret += self.locals["rewards"]
            for i, info in enumerate(self.locals["infos"]):
                self.env_ret[i] += info["env_reward"]
                self.won[i] |= bool(info.get("success", 0.0))
                if self.locals["dones"][i]:
                    row = {"env_steps": self.num_timesteps, "d2r_return": float(self.ret[i])}
                    row["env_return"] = float(self.env_ret[i])  # Meta-World's shaped reward
                    row["success"] = bool(self.won[i])
                    log.write(json.dumps(row) + "\n")
                    log.flush()
                    self.ret[i], self.env_ret[i], self.won[i] = 0.0, 0.0, False
            return True

    model = SAC("MlpPolicy", total_timer, learning_starts=args.learning_starts, seed=args.seed)
    t0 = time.perf_counter()
    model.learn(total_timesteps=args.steps, callback=Episodes())
    wall = time.perf_counter() - t0
    total_timer.close()
    log.close()
    summary = {
        "task": args.task,
        "envs": args.envs,
        "env_steps": args.steps,
        "wall_s": round(wall, 1),
        "env_steps_per_s": round(args.steps / wall, 2),
        "share_env": round(env_timer.seconds / wall, 3),  # physics + grid-frame rendering
        "share_reward": round((total_timer.seconds - env_timer.seconds) / wall, 3),
        "share_sac": round(1 - total_timer.seconds / wall, 3),  # updates, action selection
    }
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot(args.out)
    print(json.dumps(summary))
    return 0


def plot(out: Path, window: int = 10) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(x) for x in (out / "episodes.jsonl").read_text().splitlines()]
    x = np.array([r["env_steps"] for r in rows])
    k = min(window, len(rows)) or 1
    panels = [
        ("d2r_return", "Dream2Reward return\n(what the agent maximises)"),
        ("env_return", "Meta-World's shaped return\n(not seen by the agent)"),
        ("success", "success (env flag, any step;\nnot seen by the agent)"),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(12.5, 3.4))
    for ax, (key, label) in zip(axes, panels, strict=True):
        y = np.array([r[key] for r in rows], float)
        if key != "success":
            ax.plot(x, y, ".", alpha=0.3, label="episode")
        ax.plot(
            x[k - 1 :],
            np.convolve(y, np.ones(k) / k, mode="valid"),
            "-",
            lw=2,
            label=f"mean of last {k} episodes",
        )
        ax.set_xlabel("env steps")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    axes[2].set_ylim(-0.03, 1.03)
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
