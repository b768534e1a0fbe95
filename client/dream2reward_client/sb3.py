"""`RewardVecEnv`: Dream2Reward rewards for a Stable-Baselines3 `VecEnv`, N envs scored in one
concurrent round per step. Needs `pip install 'dream2reward-client[sb3]'` (SB3 brings torch;
`import dream2reward_client` alone never imports SB3 or torch).

    from stable_baselines3.common.env_util import make_vec_env
    fps = RewardClient("localhost:50051").info().fps
    venv = make_vec_env(make_env, n_envs=16, wrapper_class=GridCamera, wrapper_kwargs={"fps": fps})
    venv = RewardVecEnv(venv, "localhost:50051", task="open the door")

Each sub-env is wrapped in a `GridCamera` (outermost, as `wrapper_class` puts it), so it renders
its own grid frames, in its worker process under SubprocVecEnv, and the terminal frame before
SB3 resets it. `infos[i]["d2r"]` holds env i's latest grid result (raw, angular, ...), `ready`,
`fresh` and `reward`; `infos[i]["env_reward"]` the env's own. Options as for
`gym.Dream2RewardWrapper`; `client_options` (a dict) go to the AsyncRewardClient.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper

from dream2reward_client.fleet import FIELDS, FleetStep, GridFrame, RewardFleet


class RewardVecEnv(VecEnvWrapper):
    def __init__(
        self,
        venv: VecEnv,
        target: str,
        task: str | Sequence[str],
        client_options: dict | None = None,
        **settings,
    ):
        super().__init__(venv)
        try:
            self.views = venv.get_attr("d2r_view")
            grids = venv.get_attr("d2r_grid")
        except (AttributeError, EOFError):  # EOFError: a SubprocVecEnv worker died of it
            raise ValueError(
                "wrap each sub-env in dream2reward_client.camera.GridCamera so it renders its "
                "grid frames: make_vec_env(..., wrapper_class=GridCamera, "
                "wrapper_kwargs={'fps': client.info().fps})"
            ) from None
        self.fleet = RewardFleet(venv.num_envs, target, task, client_options, **settings)
        self.fleet.check_grids(grids)

    def reset(self):
        obs = self.venv.reset()
        self.reset_infos = [dict(i) for i in _base(self.venv).reset_infos]
        firsts = {i: _required(info, i) for i, info in enumerate(self.reset_infos)}
        self.fleet.check(self.views, firsts)
        self.fleet.step({}, set(firsts), firsts)
        return obs

    def step_wait(self):
        obs, env_reward, dones, infos = self.venv.step_wait()
        frames = {}
        for i, info in enumerate(infos):
            f = GridFrame.pop(info)
            if f is not None:
                frames[i] = f
        ended = {i for i in range(self.num_envs) if dones[i]}
        started = {}
        for i in ended:  # SB3 has reset these already: their first frames are in reset_infos
            self.reset_infos[i] = dict(_base(self.venv).reset_infos[i])
            started[i] = _required(self.reset_infos[i], i)
        self.fleet.check(self.views, started)
        out = self.fleet.step(frames, ended, started)
        reward = self.fleet.combine(env_reward, out.reward).astype(np.float32)
        for i, info in enumerate(infos):
            info["d2r"] = _env_info(out, i)
            info["env_reward"] = float(env_reward[i])
        return obs, reward, dones, infos

    def close(self) -> None:
        self.fleet.close()
        self.venv.close()


def _base(venv: VecEnv) -> VecEnv:
    """The VecEnv under any VecEnvWrappers (VecMonitor, VecNormalize, ...): the one whose
    `reset_infos` hold the sub-envs' reset frames (a wrapper's own stay empty)."""
    while isinstance(venv, VecEnvWrapper):
        venv = venv.venv
    return venv


def _required(info: dict, i: int) -> GridFrame:
    f = GridFrame.pop(info)
    if f is None:
        raise ValueError(
            f"env {i} gave no frame on reset: wrap each sub-env in GridCamera "
            "(dream2reward_client.camera) as its outermost wrapper"
        )
    return f


def _env_info(out: FleetStep, i: int) -> dict:
    d = {k: float(out.results[k][i]) for k in FIELDS}
    d.update(ready=bool(out.ready[i]), fresh=bool(out.fresh[i]), reward=float(out.reward[i]))
    return d
