"""`RewardWrapper`: a Gymnasium wrapper that scores every step with a Dream2Reward server.

    env = RewardWrapper(gym.make(...), RewardClient("localhost:50051"), task="open the door")

Each step renders a frame (`env.render()`, or `camera(env)` if given), streams it with the
step's simulated timestamp, and puts the components in `info["d2r"]`. `mode="replace"`
returns the Dream2Reward reward instead of the environment's, `mode="add"` returns
env reward + scale · reward. Steps without a reward yet (the first h grid steps, off-grid
frames) use `not_ready_reward` and say so in `info["d2r"]["ready"]`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict

import gymnasium as gym
import numpy as np

from dream2reward_client.client import RewardClient, ScoreStream
from dream2reward_client.types import Episode


class RewardWrapper(gym.Wrapper):
    def __init__(
        self,
        env: gym.Env,
        client: RewardClient,
        task: str,
        camera: Callable[[gym.Env], np.ndarray] | None = None,
        mode: str = "replace",
        scale: float = 1.0,
        use: str = "raw",
        not_ready_reward: float = 0.0,
        flip: bool = False,
        fps: float | None = None,
    ):
        super().__init__(env)
        if mode not in ("replace", "add"):
            raise ValueError("mode must be 'replace' or 'add'")
        if use not in ("raw", "normalized"):
            raise ValueError("use must be 'raw' or 'normalized'")
        self.client, self.task, self.camera = client, task, camera
        self.mode, self.scale, self.use, self.flip = mode, scale, use, flip
        self.not_ready_reward = not_ready_reward
        dt = getattr(env.unwrapped, "dt", None)
        self.fps = fps or (1.0 / dt if dt else None)
        self._stream: ScoreStream | None = None
        self._t = 0

    def _frame(self) -> np.ndarray:
        frame = self.camera(self.env) if self.camera else self.env.render()
        if frame is None:
            raise RuntimeError(
                "env.render() returned None: create the env with "
                "render_mode='rgb_array' or pass camera="
            )
        frame = np.asarray(frame)
        return np.ascontiguousarray(frame[::-1]) if self.flip else frame

    def _score(self) -> dict:
        ts = self._t / self.fps if self.fps else None
        r = self._stream.score(self._frame(), ts)
        self._t += 1
        return asdict(r)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._close_stream()
        self._stream = self.client.stream(
            Episode(task=self.task, fps=self.fps, normalized=self.use == "normalized")
        )
        self._stream.__enter__()
        self._t = 0
        info = dict(info)
        info["d2r"] = self._score()
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        d2r = self._score()
        value = d2r[self.use] if d2r["ready"] else self.not_ready_reward
        out = value if self.mode == "replace" else reward + self.scale * value
        info = dict(info)
        info["d2r"] = d2r
        info["env_reward"] = reward
        if terminated or truncated:
            self._close_stream()
        return obs, float(out), terminated, truncated, info

    def _close_stream(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def close(self) -> None:
        self._close_stream()
        super().close()
