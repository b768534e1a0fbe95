"""Online RL: SAC (Stable-Baselines3) on a Meta-World task, trained on one of three rewards, and
resumable (README, "Online SAC").

- `--reward d2r`: Dream2Reward's normalised reward (`--use raw` for an uncalibrated model) from
  a running `d2r serve`. N Meta-World envs in SubprocVecEnv workers, each wrapped in
  `GridCamera` (renders only the grid frames), under `RewardVecEnv` (the N frames of a step
  scored in one round).
- `--reward sparse`: the env's success flag at each step (1 or 0); nothing is rendered.
- `--reward shaped`: Meta-World's own shaped reward (the reference); nothing is rendered.

The agent sees only its reward; the env's success flag and shaped reward are logged, never used
(except by the reward they are). Every `--chunk` env steps the run saves the model, its replay
buffer and its episode log under OUT/checkpoint/; started again with the same OUT it goes on
from there (a run that is killed loses at most one chunk), and once OUT holds `--steps` it only
rewrites the summary. Chunks are whole episodes of every env, so no episode is cut. A resumed
run is not bitwise the run that was not stopped (SB3 does not save its random generators).

    d2r serve &                                  # the embedded default model on :50051
    python examples/online_sac/run.py --reward d2r --task reach-v3 --out runs/sac/reach-v3-d2r-0

Writes OUT/episodes.jsonl (one line per finished episode), OUT/summary.json (with the
final-block success rate: the last `--final-block` share of the env steps) and OUT/curve.png,
both rewritten at every checkpoint. One run.py at a time writes an OUT (a lock file).
`examples/online_sac/grid.sh` runs (and resumes) the tasks × seeds × rewards grid.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from episodes import Tally, final_block, read_episodes, truncate_episodes
from wrappers import EnvReward, StepTimer

REWARDS = ("d2r", "sparse", "shaped")
# what a resume keeps (a run from before a key existed had its default)
RUN = {
    "reward": None,
    "task": None,
    "seed": None,
    "envs": None,
    "horizon": None,
    "size": None,
    "buffer_size": None,
    "fast_render": False,
    "use": "normalized",
}


def make_env(
    task: str, size: int, horizon: int, render: bool, fast_render: bool = False, seed: int = 0
):
    import gymnasium as gym
    import metaworld  # noqa: F401 - registers the envs

    view = {"render_mode": "rgb_array", "camera_name": "corner", "width": size, "height": size}
    env = gym.make(
        "Meta-World/MT1",
        env_name=task,
        seed=seed,  # MT1's 50 training configurations: the same for a seed, resumed or not
        max_episode_steps=horizon,
        **(view if render else {}),
    )
    if render and fast_render:
        import mujoco

        # shadows and reflections are most of OSMesa's time (docs/guide/rl.md, "Online SAC");
        # the frames are not the ones the model was trained on: its rewards shift
        scene = env.unwrapped.mujoco_renderer._get_viewer("rgb_array").scn
        scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = 0
        scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = 0
    return env


def parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--reward", choices=REWARDS, default="d2r", help="what the agent maximises")
    p.add_argument("--target", default="localhost:50051", help="the d2r serve address (d2r)")
    p.add_argument(
        "--use",
        choices=("normalized", "raw"),
        default="normalized",
        help="d2r: the per-task normalised reward (a calibrated model), or raw",
    )
    p.add_argument("--task", default="reach-v3", help="Meta-World env name")
    p.add_argument("--envs", type=int, default=2, help="parallel envs (SubprocVecEnv)")
    p.add_argument("--steps", type=int, default=10_000, help="env steps, summed over the envs")
    p.add_argument("--chunk", type=int, default=6_000, help="env steps between checkpoints")
    p.add_argument("--horizon", type=int, default=150, help="env steps per episode")
    p.add_argument("--size", type=int, default=160, help="render size, pixels (square; d2r)")
    p.add_argument(
        "--fast-render",
        action="store_true",
        help="d2r: render without shadows and reflections (about 4x faster frames; the rewards "
        "shift, as from another lighting)",
    )
    p.add_argument(
        "--buffer-size",
        type=int,
        default=100_000,
        help="replay buffer (a run of ≤ this many "
        "steps never drops one; a checkpoint saves all of it)",
    )
    p.add_argument("--learning-starts", type=int, default=1000, help="random steps first")
    p.add_argument("--final-block", type=float, default=0.1, help="share of steps: final block")
    p.add_argument("--seed", type=int, default=0, help="SAC and env seed")
    p.add_argument("--out", type=Path, required=True, help="the run's folder (resumes from it)")
    return p.parse_args(argv)


def build_env(args):
    """The VecEnv the agent trains on, and the timer around the env alone (physics + frames)."""
    if args.reward != "d2r":
        env_timer = StepTimer(vec_env(args, render=False))
        return StepTimer(EnvReward(env_timer, sparse=args.reward == "sparse")), env_timer
    from dream2reward.data.metaworld_tasks import INSTRUCTIONS
    from dream2reward_client import RewardClient
    from dream2reward_client.camera import GridCamera
    from dream2reward_client.sb3 import RewardVecEnv

    with RewardClient(args.target) as c:
        fps = c.info().fps
    env_timer = StepTimer(vec_env(args, render=True, wrap=(GridCamera, {"fps": fps})))
    reward = RewardVecEnv(env_timer, args.target, INSTRUCTIONS[args.task], use=args.use)
    return StepTimer(reward), env_timer


def vec_env(args, render: bool, wrap: tuple | None = None):
    """`args.envs` SubprocVecEnv workers, env `rank` on MT1's configurations of seed
    `1000 * args.seed + rank` (with one MT1 seed for all, every env would draw the same
    configuration at every reset: Meta-World's reset ignores its seed), as SB3's make_vec_env
    otherwise builds them (Monitor, then the wrapper; reset seeds `args.seed + rank`)."""
    from stable_baselines3.common.monitor import Monitor
    from stable_baselines3.common.vec_env import SubprocVecEnv

    def one(rank: int):
        def make():
            env = make_env(
                args.task,
                args.size,
                args.horizon,
                render,
                args.fast_render,
                1000 * args.seed + rank,
            )
            env = Monitor(env)
            return wrap[0](env, **wrap[1]) if wrap else env

        return make

    venv = SubprocVecEnv([one(rank) for rank in range(args.envs)])
    venv.seed(args.seed)
    return venv


def main(argv: list[str] | None = None) -> int:
    args = parse(argv)
    os.environ.setdefault("MUJOCO_GL", "osmesa")
    os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)  # SAC's small networks; the cores go to the envs and the server
    args.out.mkdir(parents=True, exist_ok=True)
    lock = hold(args.out)  # noqa: F841 - held until the process ends
    ckpt = args.out / "checkpoint"
    state = json.loads((ckpt / "state.json").read_text()) if (ckpt / "state.json").exists() else {}
    run = {k: getattr(args, k) for k in RUN}
    if state and {**RUN, **state["run"]} != run:
        raise SystemExit(
            f"{args.out} holds another run ({state['run']}): resume it with those flags, or "
            "give a new --out"
        )
    state["run"] = run
    done = state.get("env_steps", 0)
    episodes = args.out / "episodes.jsonl"
    truncate_episodes(episodes, done)  # rows a killed chunk wrote after its last checkpoint
    if done < args.steps:
        total, env_timer = build_env(args)
        if done:
            model = SAC.load(ckpt / state["model"], env=total, device="cpu")
            model.load_replay_buffer(ckpt / state["replay"])
            print(f"resuming {args.out} at {done} env steps")
        else:
            start = args.learning_starts
            model = SAC(
                "MlpPolicy",
                total,
                buffer_size=args.buffer_size,
                learning_starts=start,
                seed=args.seed,
                device="cpu",
            )
        log = episodes.open("a")

        class Episodes(BaseCallback):
            """One line per finished episode: its return, Meta-World's, and the env's success."""

            def _on_training_start(self) -> None:
                self.tally = Tally(args.envs)

            def _on_step(self) -> bool:
                got = self.locals
                for row in self.tally.step(got["rewards"], got["infos"], got["dones"]):
                    log.write(json.dumps({"env_steps": self.num_timesteps, **row}) + "\n")
                    log.flush()
                return True

        whole = args.horizon * args.envs  # a chunk of whole episodes of every env
        chunk = max(whole, -(-args.chunk // whole) * whole)
        while done < args.steps:
            t0, env0, tot0 = time.perf_counter(), env_timer.seconds, total.seconds
            n = min(chunk, args.steps - done)
            model.learn(total_timesteps=n, callback=Episodes(), reset_num_timesteps=False)
            done = model.num_timesteps
            for key, value in (
                ("wall_s", time.perf_counter() - t0),
                ("env_s", env_timer.seconds - env0),
                ("total_s", total.seconds - tot0),
            ):
                state[key] = state.get(key, 0.0) + value
            state["env_steps"] = done
            save(model, ckpt, state)
            report(args, state, episodes)  # a run in progress shows in report.py as it goes
        total.close()
        log.close()
    print(json.dumps(report(args, state, episodes)))
    return 0


def hold(out: Path):
    """An exclusive lock on OUT: a second run.py on the same folder is refused, not interleaved."""
    import fcntl

    f = (out / ".lock").open("w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        raise SystemExit(
            f"{out} is being written by another run.py: wait for it, or stop it"
        ) from None
    return f


def report(args, state: dict, episodes: Path) -> dict:
    """OUT/summary.json and OUT/curve.png as of the last checkpoint."""
    summary = summarise(args, state, read_episodes(episodes))
    (args.out / "summary.json").write_text(json.dumps(summary, indent=1) + "\n")
    plot(args.out)
    return summary


def save(model, ckpt: Path, state: dict) -> None:
    """The model and its replay buffer under names of their step, then the state that names
    them (the commit point: a run killed before it resumes from the previous pair), then the
    previous pair goes."""
    ckpt.mkdir(parents=True, exist_ok=True)
    n = state["env_steps"]
    state["model"], state["replay"] = f"model-{n}.zip", f"replay-{n}.pkl"
    model.save(ckpt / state["model"])
    model.save_replay_buffer(ckpt / state["replay"])  # a local file: never on the wire
    (ckpt / "state.tmp.json").write_text(json.dumps(state))
    os.replace(ckpt / "state.tmp.json", ckpt / "state.json")
    for f in ckpt.iterdir():
        if f.suffix in (".zip", ".pkl") and f.name not in (state["model"], state["replay"]):
            f.unlink()


def summarise(args, state: dict, rows: list[dict]) -> dict:
    wall = state.get("wall_s", 0.0) or 1.0
    steps = state.get("env_steps", 0)
    block = final_block(rows, steps, args.final_block)
    return {
        "task": args.task,
        "reward": args.reward,
        "seed": args.seed,
        "envs": args.envs,
        "fast_render": args.fast_render,
        "target_steps": args.steps,
        "env_steps": steps,
        "episodes": len(rows),
        "final_block_from": block["from"],
        "final_episodes": block["episodes"],
        "final_success": block["success"],
        "final_env_return": block["env_return"],
        "final_return": block["return"],
        "wall_s": round(wall, 1),
        "env_steps_per_s": round(steps / wall, 2),
        "share_env": round(state.get("env_s", 0.0) / wall, 3),  # physics + grid-frame rendering
        "share_reward": round((state.get("total_s", 0.0) - state.get("env_s", 0.0)) / wall, 3),
        "share_sac": round(1 - state.get("total_s", 0.0) / wall, 3),  # updates, actions
    }


def plot(out: Path, window: int = 10) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_episodes(out / "episodes.jsonl")
    if not rows:
        return
    x = np.array([r["env_steps"] for r in rows])
    k = min(window, len(rows))
    panels = [
        ("return", "its reward's return\n(what the agent maximises)"),
        ("env_return", "Meta-World's shaped return"),
        ("success", "success (env flag, any step)"),
    ]
    fig, axes = plt.subplots(1, 3, figsize=(12.5, 3.4))
    for ax, (key, label) in zip(axes, panels, strict=True):
        y = np.array([r[key] for r in rows], float)
        if key != "success":
            ax.plot(x, y, ".", alpha=0.3, label="episode")
        smooth = np.convolve(y, np.ones(k) / k, mode="valid")
        ax.plot(x[k - 1 :], smooth, "-", lw=2, label=f"mean of last {k} episodes")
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
