"""The two VecEnv wrappers of the online runs: a timer, and the env's own rewards."""

from __future__ import annotations

import time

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


class EnvReward(VecEnvWrapper):
    """Logs Meta-World's shaped reward as `infos[i]["env_reward"]` (as `RewardVecEnv` does) and,
    with `sparse`, trains on the success flag instead: 1.0 at a step whose `success` is set."""

    def __init__(self, venv, sparse: bool):
        super().__init__(venv)
        self.sparse = sparse

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, reward, dones, infos = self.venv.step_wait()
        for i, info in enumerate(infos):
            info["env_reward"] = float(reward[i])
        if self.sparse:
            reward = np.array([float(bool(i.get("success", 0.0))) for i in infos], np.float32)
        return obs, reward, dones, infos
