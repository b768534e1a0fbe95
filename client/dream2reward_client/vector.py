"""`Dream2RewardVectorWrapper`: Dream2Reward rewards for a `gymnasium.vector` env, N envs scored in
one concurrent round per step (`fleet.RewardFleet`, `stream_pool.StreamPool`).

    fps = RewardClient("localhost:50051").info().fps
    envs = gym.vector.SyncVectorEnv([lambda: GridCamera(make_env(), fps) for _ in range(16)])
    envs = Dream2RewardVectorWrapper(envs, "localhost:50051", task="open the door")

Each sub-env is wrapped in a `GridCamera` (it renders its own grid frames, in its worker for an
AsyncVectorEnv); this wrapper scores them. Autoreset modes NEXT_STEP (the default: the step
after an episode ends resets that env, its reward is 0) and SAME_STEP (the terminal frame is
in `final_info`) are supported. `infos["d2r"]` holds (N,) arrays: reward, ready, fresh, and the
latest grid result's raw, angular, magnitude, normalized; `infos["env_reward"]` the env's own.
Options as for `gym.Dream2RewardWrapper`; `client_options` (a dict) go to the AsyncRewardClient.
"""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode

from dream2reward_client.camera import FRAME, SPAN, TIME
from dream2reward_client.fleet import FleetStep, GridFrame, RewardFleet

KEYS = (FRAME, TIME, SPAN)


class Dream2RewardVectorWrapper(gym.vector.VectorWrapper):
    def __init__(
        self,
        env: gym.vector.VectorEnv,
        target: str,
        task: str | Sequence[str],
        client_options: dict | None = None,
        **settings,
    ):
        super().__init__(env)
        self.autoreset = env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP)
        if self.autoreset not in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP):
            raise ValueError(
                f"autoreset mode {self.autoreset} is not supported: make the vector env with "
                "autoreset_mode=AutoresetMode.NEXT_STEP (the default) or SAME_STEP"
            )
        self.views = sub_env_attr(env, "d2r_view")
        grids = sub_env_attr(env, "d2r_grid")
        self.fleet = RewardFleet(env.num_envs, target, task, client_options, **settings)
        self.fleet.check_grids(grids)
        self._resetting = np.zeros(env.num_envs, bool)  # NEXT_STEP: reset on this step

    def reset(self, *, seed=None, options=None):
        obs, infos = self.env.reset(seed=seed, options=options)
        firsts = _frames(infos, range(self.num_envs), "reset")
        self.fleet.check(self.views, firsts)
        self.fleet.step({}, set(range(self.num_envs)), firsts)
        self._resetting[:] = False
        return obs, _with_d2r(infos, self.fleet.state(set(firsts)), np.zeros(self.num_envs))

    def step(self, actions):
        obs, env_reward, terminated, truncated, infos = self.env.step(actions)
        done = np.logical_or(terminated, truncated)
        n = range(self.num_envs)
        if self.autoreset == AutoresetMode.NEXT_STEP:
            restart = [i for i in n if self._resetting[i]]
            started = _frames(infos, restart, "autoreset")
            frames = _frames(infos, [i for i in n if not self._resetting[i]], None)
            self._resetting = done.copy()
            ended = {i for i in n if done[i]}
        else:  # SAME_STEP: the terminal step's info is final_info, the reset's is info
            ended = {i for i in n if done[i]}
            final = infos.get("final_info", {})
            frames = _frames(final, sorted(ended), None)
            frames.update(_frames(infos, [i for i in n if not done[i]], None))
            started = _frames(infos, sorted(ended), "autoreset")
            _strip(final)
        self.fleet.check(self.views, started)
        out = self.fleet.step(frames, ended, started)
        reward = self.fleet.combine(env_reward, out.reward)
        if self.autoreset == AutoresetMode.NEXT_STEP:
            reward[[i in started for i in n]] = 0.0  # a reset step is no transition
        return obs, reward, terminated, truncated, _with_d2r(infos, out, env_reward)

    def close(self, **kwargs):
        self.fleet.close()
        return super().close(**kwargs)


def sub_env_attr(env, name: str) -> list:
    try:
        return list(env.get_attr(name))
    except AttributeError:
        raise ValueError(
            "wrap each sub-env in dream2reward_client.camera.GridCamera(env, fps) so it renders "
            "its grid frames: gym.vector.SyncVectorEnv([lambda: GridCamera(make_env(), fps)])"
        ) from None


def _frames(infos: dict, envs, required: str | None) -> dict[int, GridFrame]:
    """The grid frames of `envs` in a vector info dict (a frame is required on a reset)."""
    have = infos.get("_" + FRAME)
    out = {}
    for i in envs:
        if have is not None and have[i]:
            out[i] = GridFrame(infos[FRAME][i], float(infos[TIME][i]), int(infos[SPAN][i]))
        elif required:
            raise ValueError(
                f"env {i} gave no frame on {required}: wrap each sub-env in GridCamera "
                "(dream2reward_client.camera) as its outermost wrapper"
            )
    return out


def _strip(infos: dict) -> None:
    for k in KEYS:
        infos.pop(k, None)
        infos.pop("_" + k, None)


def _with_d2r(infos: dict, out: FleetStep, env_reward) -> dict:
    _strip(infos)
    infos["d2r"] = {"reward": out.reward, "ready": out.ready, "fresh": out.fresh, **out.results}
    infos["env_reward"] = np.asarray(env_reward, np.float64)
    return infos


def __getattr__(name: str):
    """`VectorRewardWrapper`, the old name (it shadowed gymnasium's), still imports."""
    if name == "VectorRewardWrapper":
        import warnings

        warnings.warn(
            "dream2reward_client.vector.VectorRewardWrapper is now Dream2RewardVectorWrapper "
            "(the old name shadowed gymnasium.vector.VectorRewardWrapper)",
            DeprecationWarning,
            stacklevel=2,
        )
        return Dream2RewardVectorWrapper
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
