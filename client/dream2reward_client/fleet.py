"""`RewardFleet`: the reward side of N envs, shared by the gymnasium.vector and SB3 wrappers.

Each vector step it takes the grid frames the sub-envs' `GridCamera`s put in their infos
(terminal frames, and first frames of episodes the vector env reset), scores all of them in one
concurrent round of a `StreamPool`, and returns every env's step reward (`StepRewards`: hold or
spread between grid frames). The first frame of each env is checked against the training view.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from dream2reward_client.camera import FRAME, SPAN, TIME
from dream2reward_client.grid import StepGrid
from dream2reward_client.gym import check_grid, check_use, training_view
from dream2reward_client.step_reward import RewardSettings, StepRewards
from dream2reward_client.stream_pool import StreamPool, Turn
from dream2reward_client.types import Episode
from dream2reward_client.view import View

FIELDS = ("raw", "angular", "magnitude", "progress", "normalized", "familiarity")


@dataclass(frozen=True)
class GridFrame:
    """A grid frame as a GridCamera reported it."""

    pixels: np.ndarray  # (H, W, 3) uint8
    time: float  # simulated seconds since reset
    span: int  # env steps until the next grid frame

    @classmethod
    def pop(cls, info: dict) -> GridFrame | None:
        """The frame in a (single env's) info dict, removed from it; None when it has none."""
        if FRAME not in info:
            return None
        return cls(info.pop(FRAME), float(info.pop(TIME)), int(info.pop(SPAN)))


@dataclass(frozen=True)
class FleetStep:
    """One vector step's rewards, (N,) arrays."""

    reward: np.ndarray  # the Dream2Reward reward of each env's step
    ready: np.ndarray  # a grid reward existed for it
    fresh: np.ndarray  # a grid frame was scored with it
    results: dict[str, np.ndarray]  # the latest grid result's raw, angular, magnitude, ...


class RewardFleet:
    def __init__(
        self,
        num_envs: int,
        target: str,
        task: str | Sequence[str],
        client_options: dict | None = None,
        **settings,
    ):
        """`settings`: step_reward.RewardSettings; `client_options`: AsyncRewardClient's."""
        tasks = [task] * num_envs if isinstance(task, str) else list(task)
        if len(tasks) != num_envs:
            raise ValueError(f"{len(tasks)} tasks for {num_envs} envs: give one, or one per env")
        self.n, self.tasks = num_envs, tasks
        self.config = RewardSettings(**settings)
        self.pool = StreamPool(target, **(client_options or {}))
        try:
            self.info = self.pool.info()
            check_use(self.config, self.info)
            self.expect = training_view(self.config.expect, self.info)
        except BaseException:
            self.pool.close()
            raise
        self.rewards = [StepRewards(self.config, t) for t in tasks]
        self._checked = [False] * num_envs

    def check_grids(self, grids: Sequence[StepGrid]) -> None:
        """Every sub-env's GridCamera renders for the served model's grid."""
        try:
            for i, g in enumerate(grids):
                check_grid(g, self.info, f"env {i}")
        except BaseException:
            self.close()
            raise

    def check(self, views: Sequence[View], firsts: dict[int, GridFrame]) -> None:
        """The training-view check, once per env, on its first frame."""
        if self.expect is None:
            return
        for i, f in firsts.items():
            if not self._checked[i]:
                h, w = f.pixels.shape[:2]
                self.expect.check(views[i], h, w, self.config.on_mismatch, env=f"env {i}")
                self._checked[i] = True

    def step(
        self,
        frames: dict[int, GridFrame],
        ended: set[int] = frozenset(),
        started: dict[int, GridFrame] | None = None,
    ) -> FleetStep:
        """Score `frames` (env -> this step's grid frame), end the episodes in `ended`, start
        new ones with the first frames in `started`; one concurrent round. The rewards are
        those of the episodes the step belonged to (before any restart)."""
        started = started or {}
        turns = {}
        for i in set(frames) | set(ended) | set(started):
            f, s = frames.get(i), started.get(i)
            turns[i] = Turn(
                frame=f.pixels if f else None,
                timestamp=f.time if f else None,
                end=i in ended,
                start=self._episode(i) if s else None,
                first=s.pixels if s else None,
                first_timestamp=s.time if s else None,
            )
        results = self.pool.round(turns) if turns else {}
        for i, f in frames.items():
            self.rewards[i].scored(results[i].frame, f.span)
        out = self.state(set(frames))
        for i, s in started.items():
            self.rewards[i] = StepRewards(self.config, self.tasks[i])
            self.rewards[i].scored(results[i].first, s.span)
        return out

    def combine(self, env_reward: np.ndarray, d2r: np.ndarray) -> np.ndarray:
        """The reward the agent sees, by `mode`."""
        return self.config.combine(np.asarray(env_reward, np.float64), np.asarray(d2r, np.float64))

    def close(self) -> None:
        self.pool.close()

    def _episode(self, i: int) -> Episode:
        return Episode(task=self.tasks[i], normalized=self.config.use == "normalized")

    def state(self, fresh: set[int]) -> FleetStep:
        """Every env's current reward; `fresh`: the envs scored this step."""
        rs = self.rewards
        last = [r.last for r in rs]
        return FleetStep(
            reward=np.array([r.reward() for r in rs], np.float64),
            ready=np.array([r.ready for r in rs]),
            fresh=np.array([i in fresh for i in range(self.n)]),
            results={
                k: np.array([getattr(x, k) if x else np.nan for x in last], np.float64)
                for k in FIELDS
            },
        )
