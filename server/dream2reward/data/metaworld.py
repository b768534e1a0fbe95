"""Meta-World v3 demonstration and labelled-rollout generator (`d2r data metaworld`).

Frames come from the `corner` camera, rendered offscreen by MuJoCo through OSMesa and
flipped upright. One frame is kept every `frame_interval` env steps, starting with the
frame after reset; timestamps are simulated seconds (frame_skip 5 × 2.5 ms = 12.5 ms per
env step), so `frame_interval=4` gives a 20 fps episode.

Episode length rule (the same for every mode of a given seed): the expert is first run
without rendering on that seed's configuration; its first-success step plus `tail_steps`
is the episode length L. Seeds on which the expert itself fails are skipped. Every mode
then runs exactly L steps, so successes and failures of a seed have identical durations.

Modes:
    expert      the scripted policy from `metaworld.policies` (positives)
    noise       expert action + N(0, noise_std²) per dimension, clipped to [-1, 1]
    stall       expert for a random 20-60 % of its success time, then the arm holds still
    wrong_task  the scripted policy of a different task, acting on this task's scene
    random      uniform random actions

Label: `success` is the environment's own flag set at any step of the episode (the
benchmark convention: door-open's flag stays on for only a few steps). The mode name is
recorded in `source` only, never used as a label.

Determinism: configuration `seed` selects Meta-World task `seed % 50` of
`MT1(env, seed=seed // 50)`; the action-noise RNG is seeded from (seed, mode, task).
"""

from __future__ import annotations

import os
import zlib
from collections.abc import Iterator
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dream2reward.data.dataset import DatasetWriter
from dream2reward.data.episode import Episode
from dream2reward.data.metaworld_tasks import ALL_TASKS, INSTRUCTIONS
from dream2reward.errors import D2RError

MODES = ("expert", "noise", "stall", "wrong_task", "random")
SECONDS_PER_STEP = 5 * 0.0025


@dataclass(frozen=True)
class GeneratorConfig:
    # Meta-World env names (keys of INSTRUCTIONS).
    tasks: tuple[str, ...] = ALL_TASKS
    # Configuration seeds per task: seed_start .. seed_start + seeds_per_task - 1.
    seeds_per_task: int = 10
    seed_start: int = 0
    # Rollout modes to record for every seed (see module docstring).
    modes: tuple[str, ...] = ("expert",)
    # Rendered frame size (square), pixels.
    resolution: int = 224
    # Keep one frame every this many env steps (4 -> 20 fps).
    frame_interval: int = 4
    # Env steps recorded after the expert's first success.
    tail_steps: int = 16
    # Std of the Gaussian action noise in `noise` mode.
    noise_std: float = 1.0
    # Parallel rendering processes.
    workers: int = 1

    def __post_init__(self) -> None:
        unknown = [t for t in self.tasks if t not in INSTRUCTIONS]
        if unknown:
            raise D2RError(f"unknown Meta-World tasks {unknown}; choose from {list(ALL_TASKS)}")
        bad = [m for m in self.modes if m not in MODES]
        if bad:
            raise D2RError(f"unknown modes {bad}; choose from {list(MODES)}")

    @property
    def fps(self) -> float:
        return 1.0 / (self.frame_interval * SECONDS_PER_STEP)


def generate(cfg: GeneratorConfig, out: str | Path, progress: bool = True) -> int:
    """Write episodes into dataset `out` (resuming: ids already present are skipped)."""
    from tqdm import tqdm

    writer = DatasetWriter(out)
    jobs = [
        (task, seed)
        for task in cfg.tasks
        for seed in range(cfg.seed_start, cfg.seed_start + cfg.seeds_per_task)
        if not all(episode_id(task, m, seed) in writer for m in cfg.modes)
    ]
    written = 0
    bar = tqdm(total=len(jobs), desc="meta-world", unit="seed", disable=not progress)
    with ProcessPoolExecutor(max_workers=cfg.workers) if cfg.workers > 1 else _Inline() as pool:
        for episodes in pool.map(_render_seed, [cfg] * len(jobs), *zip(*jobs, strict=True)):
            for ep in episodes:
                if ep.id not in writer:
                    writer.add(ep, fps=cfg.fps)
                    written += 1
            bar.update(1)
    bar.close()
    return written


def episode_id(task: str, mode: str, seed: int) -> str:
    return f"{task.removesuffix('-v3')}-{mode}-s{seed:06d}"


def _render_seed(cfg: GeneratorConfig, task: str, seed: int) -> list[Episode]:
    """All requested modes for one (task, seed); [] when the expert fails on this seed."""
    sim = _Sim(task, seed, cfg)
    length = sim.expert_length()
    if length is None:
        return []
    return [sim.rollout(mode, length) for mode in cfg.modes]


class _Sim:
    def __init__(self, task: str, seed: int, cfg: GeneratorConfig):
        os.environ.setdefault("MUJOCO_GL", "osmesa")
        os.environ.setdefault("PYOPENGL_PLATFORM", "osmesa")
        import warnings

        warnings.filterwarnings("ignore")
        import metaworld
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
        from metaworld.policies import ENV_POLICY_MAP

        self.task, self.seed, self.cfg = task, seed, cfg
        self.mt_task = metaworld.MT1(task, seed=seed // 50).train_tasks[seed % 50]
        self.env = ALL_V3_ENVIRONMENTS[task](
            render_mode="rgb_array",
            camera_name="corner",
            width=cfg.resolution,
            height=cfg.resolution,
        )
        self.env.set_task(self.mt_task)
        self.policies = ENV_POLICY_MAP
        self.expert = ENV_POLICY_MAP[task]()

    def expert_length(self) -> int | None:
        obs, _ = self.env.reset()
        for step in range(1, self.env.max_path_length):
            obs, _, _, _, info = self.env.step(self.expert.get_action(obs))
            if info["success"]:
                return min(step + self.cfg.tail_steps, self.env.max_path_length - 1)
        return None

    def rollout(self, mode: str, length: int) -> Episode:
        rng = np.random.default_rng([self.seed, MODES.index(mode), zlib.crc32(self.task.encode())])
        act = self._actor(mode, length, rng)
        obs, _ = self.env.reset()
        frames, steps, success = [self._frame()], [0], False
        for step in range(1, length + 1):
            obs, _, _, _, info = self.env.step(act(step, obs))
            success = success or bool(info["success"])
            if step % self.cfg.frame_interval == 0:
                frames.append(self._frame())
                steps.append(step)
        return Episode(
            id=episode_id(self.task, mode, self.seed),
            task=INSTRUCTIONS[self.task],
            frames=np.stack(frames),
            timestamps=np.array(steps) * SECONDS_PER_STEP,
            success=success,
            source=f"metaworld/{self.task}/{mode}",
        )

    def _actor(self, mode: str, length: int, rng: np.random.Generator):
        expert = self.expert
        if mode == "expert":
            return lambda step, obs: expert.get_action(obs)
        if mode == "noise":
            std = self.cfg.noise_std
            return lambda step, obs: np.clip(expert.get_action(obs) + rng.normal(0, std, 4), -1, 1)
        if mode == "stall":
            stop = int(rng.uniform(0.2, 0.6) * (length - self.cfg.tail_steps))
            last = np.zeros(4)

            def stall(step: int, obs: np.ndarray) -> np.ndarray:
                nonlocal last
                if step <= stop:
                    last = expert.get_action(obs)
                    return last
                return np.array([0.0, 0.0, 0.0, last[3]])  # hold position, keep the grip

            return stall
        if mode == "wrong_task":
            others = [t for t in ALL_TASKS if t != self.task]
            wrong = self.policies[others[int(rng.integers(len(others)))]]()
            return lambda step, obs: wrong.get_action(obs)
        if mode == "random":
            return lambda step, obs: rng.uniform(-1, 1, 4)
        raise D2RError(f"unknown mode {mode!r}")

    def _frame(self) -> np.ndarray:
        return np.ascontiguousarray(self.env.render()[::-1])  # offscreen frames are upside down


class _Inline:
    """A stand-in for a process pool that runs jobs in this process."""

    def __enter__(self) -> _Inline:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def map(self, fn, *iterables) -> Iterator:
        return map(fn, *iterables)
