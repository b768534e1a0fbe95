"""`GridCamera`: a Gymnasium wrapper that renders only the env steps on the model's grid.

    env = GridCamera(gym.make(..., render_mode="rgb_array"), fps=client.info().fps)

On reset and on every env step that lands on the grid (`grid.StepGrid`) it renders a frame
(`env.render()`, or `camera(env)`), flips it upright when asked (`flip=None`: flip Meta-World,
whose offscreen frames come upside down), converts it to H×W×3 uint8 and puts it in `info`:

    info["d2r_frame"]  the frame             info["d2r_time"]  simulated seconds since reset
    info["d2r_span"]   env steps until the next grid frame

Other steps render nothing. The reward wrappers (`gym.Dream2RewardWrapper`, `vector`, `sb3`) read
these keys; inside a vector env each sub-env renders in its own worker, and a terminal frame is
rendered before the vector env resets the sub-env.
"""

from __future__ import annotations

from collections.abc import Callable

import gymnasium as gym
import numpy as np

from dream2reward_client.grid import StepGrid
from dream2reward_client.pixels import as_rgb
from dream2reward_client.view import DEFAULT_CAMERA, View

FRAME, TIME, SPAN = "d2r_frame", "d2r_time", "d2r_span"


class GridCamera(gym.Wrapper):
    def __init__(
        self,
        env: gym.Env,
        fps: float | str,
        camera: Callable[[gym.Env], np.ndarray] | None = None,
        flip: bool | None = None,
        env_fps: float | None = None,
    ):
        """`fps`: the model's grid rate (ModelInfo.fps), or the server's address to ask it
        for; `env_fps`: env steps per simulated second when the env has no `dt` (MuJoCo envs
        do)."""
        if isinstance(fps, str):
            from dream2reward_client.client import RewardClient

            with RewardClient(fps) as c:
                fps = c.info().fps
        super().__init__(env)
        dt = 1.0 / env_fps if env_fps else getattr(env.unwrapped, "dt", None)
        if not dt:
            raise ValueError(
                f"{type(env.unwrapped).__name__} has no `dt`: pass env_fps= (env steps per "
                "simulated second), so frames can be placed on the model's grid"
            )
        self.d2r_grid = StepGrid(float(dt), float(fps))
        self.camera = camera
        metaworld = type(env.unwrapped).__module__.startswith("metaworld")
        self.flip = metaworld if flip is None else flip
        self.d2r_view = _view(env.unwrapped, camera, self.flip, metaworld)
        self.renders = 0  # frames rendered (tests and benchmarks read it)
        self._k = 0
        self._reset_info: dict | None = None

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._k = 0
        self._reset_info = self._with_frame(info)
        return obs, self._reset_info

    def step(self, action):
        if self._reset_info is not None:
            # SB3's SubprocVecEnv resends the last reset info with every step: drop its frame
            for key in (FRAME, TIME, SPAN):
                self._reset_info.pop(key, None)
            self._reset_info = None
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._k += 1
        if self.d2r_grid.on_grid(self._k):
            info = self._with_frame(info)
        return obs, reward, terminated, truncated, info

    def _with_frame(self, info: dict) -> dict:
        frame = self.camera(self.env) if self.camera else self.env.render()
        if frame is None:
            raise RuntimeError(
                "env.render() returned None: create the env with render_mode='rgb_array' "
                "or pass camera="
            )
        self.renders += 1
        frame = np.asarray(frame)
        if self.flip:
            frame = frame[::-1]
        grid = self.d2r_grid
        out = dict(info)
        out[FRAME] = np.ascontiguousarray(as_rgb(frame))
        out[TIME] = grid.time(self._k)
        out[SPAN] = grid.span(self._k)
        return out


def _view(u: gym.Env, camera, flip: bool, metaworld: bool) -> View:
    """The camera an env renders, and whether its frames come out upright (when known)."""
    if camera is not None:
        return View()
    name = getattr(u, "camera_name", None)
    cam_id = getattr(u, "camera_id", None)
    if name is None and cam_id is not None and hasattr(u, "model"):
        name = u.model.camera(cam_id).name
    if name is None and hasattr(u, "mujoco_renderer"):
        name = DEFAULT_CAMERA
    upright = flip if metaworld else None  # Meta-World renders upside down
    return View(camera=name, upright=upright)
