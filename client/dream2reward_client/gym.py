"""`Dream2RewardWrapper`: a Gymnasium wrapper that rewards an env with a Dream2Reward server.

    env = Dream2RewardWrapper(gym.make(..., render_mode="rgb_array"), RewardClient(...), task="...")

Only the env steps that land on the model's grid are rendered and scored (`camera.GridCamera`;
for Meta-World at 80 Hz on the 26.7 fps grid: every 3rd step), so the rewards are exactly those
of offline scoring of the same frames. The steps between grid frames get the last grid reward
(`between="hold"`) or a share of it (`"spread"`, see `step_reward`). `use="normalized"` (the
default, the model card's choice for RL) needs a calibrated model; `use="raw"` does not.
`mode="replace"` returns the Dream2Reward reward, `mode="add"` env reward + scale · reward.
`info["d2r"]` holds the latest grid frame's result, `ready` (a reward exists yet), `fresh`
(scored this step) and `normalized_pooled` (the task has no calibration of its own: see
`PooledNormalizationWarning`). The first frame is checked against the model's training view (camera,
orientation, size; `view.TrainingView`).
"""

from __future__ import annotations

from collections.abc import Callable

import grpc
import gymnasium as gym
import numpy as np

from dream2reward_client.camera import FRAME, SPAN, TIME, GridCamera
from dream2reward_client.client import RewardClient, ScoreStream
from dream2reward_client.grid import StepGrid
from dream2reward_client.step_reward import RewardSettings, StepRewards
from dream2reward_client.types import Episode, ModelInfo, RewardServerError
from dream2reward_client.view import TrainingView


class Dream2RewardWrapper(gym.Wrapper):
    def __init__(
        self,
        env: gym.Env,
        client: RewardClient | str,
        task: str,
        camera: Callable[[gym.Env], np.ndarray] | None = None,
        flip: bool | None = None,
        env_fps: float | None = None,
        **settings,
    ):
        """`client`: a RewardClient, or the server's address (as the vector and SB3 wrappers
        take; the wrapper then owns the client and closes it with the env). `settings`:
        step_reward.RewardSettings (mode, scale, use, between, not_ready_reward, expect,
        on_mismatch); `camera`, `flip`, `env_fps`: see GridCamera."""
        self._owned = isinstance(client, str)
        client = RewardClient(client) if isinstance(client, str) else client
        info = client.info()
        if not isinstance(env, GridCamera):
            env = GridCamera(env, info.fps, camera, flip, env_fps)
        check_grid(env.d2r_grid, info)
        super().__init__(env)
        self.client, self.task = client, task
        self.config = RewardSettings(**settings)
        check_use(self.config, info)
        self.expect = training_view(self.config.expect, info)
        self._stream: ScoreStream | None = None
        self._rewards = StepRewards(self.config, task)
        self._checked = False

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._close_stream()
        frame = info[FRAME]
        if not self._checked and self.expect is not None:
            self.expect.check(self.env.d2r_view, *frame.shape[:2], self.config.on_mismatch)
            self._checked = True
        self._stream = self.client.stream(
            Episode(task=self.task, normalized=self.config.use == "normalized")
        )
        self._stream.__enter__()
        self._rewards = StepRewards(self.config, self.task)
        return obs, self._score(info)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        info = self._score(info)
        value = self._rewards.reward()
        out = self.config.combine(reward, value)
        info["env_reward"] = reward
        if terminated or truncated:
            self._close_stream()
        return obs, float(out), terminated, truncated, info

    def _score(self, info: dict) -> dict:
        fresh = FRAME in info
        info = dict(info)
        if fresh:
            frame, ts, span = info.pop(FRAME), info.pop(TIME), info.pop(SPAN)
            self._rewards.scored(self._stream.score(frame, ts), span)
        info["d2r"] = self._rewards.info(fresh)
        info["d2r"]["normalized_pooled"] = self._stream.normalized_pooled
        return info

    def _close_stream(self) -> None:
        if self._stream is not None:
            self._stream.close()
            self._stream = None

    def close(self) -> None:
        self._close_stream()
        if self._owned:
            self.client.close()
        super().close()


def check_use(config: RewardSettings, info: ModelInfo) -> None:
    """`normalized` needs a calibrated model."""
    if config.use == "normalized" and not info.calibrated:
        raise RewardServerError(
            grpc.StatusCode.FAILED_PRECONDITION,
            f"the served model {info.model_version} is not calibrated, so it has no "
            "'normalized' reward: pass use='raw', or calibrate it (d2r calibrate)",
        )


def check_grid(grid: StepGrid, info: ModelInfo, env: str = "the env") -> None:
    """A GridCamera made for another grid rate would send frames off the model's grid."""
    if abs(grid.fps - info.fps) > 1e-9 * info.fps:
        raise ValueError(
            f"{env}'s GridCamera renders for a {grid.fps:g} fps grid, the served model's grid is "
            f"{info.fps:g} fps: make it with GridCamera(env, fps=client.info().fps)"
        )


def training_view(expect: object, info: ModelInfo) -> TrainingView | None:
    """The view to check frames against ("model": the served model's; None: none)."""
    if expect == "model":
        return TrainingView.for_model(info)
    if expect is not None and not isinstance(expect, TrainingView):
        raise ValueError(f"expect must be a TrainingView, 'model' or None, got {expect!r}")
    return expect


def __getattr__(name: str):
    """`RewardWrapper`, the old name (it shadowed `gymnasium.RewardWrapper`), still imports."""
    if name == "RewardWrapper":
        import warnings

        warnings.warn(
            "dream2reward_client.gym.RewardWrapper is now Dream2RewardWrapper (the old name "
            "shadowed gymnasium.RewardWrapper)",
            DeprecationWarning,
            stacklevel=2,
        )
        return Dream2RewardWrapper
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
