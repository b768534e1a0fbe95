"""gymnasium.vector and Stable-Baselines3 wrappers: each env's rewards equal offline scoring
of its own grid frames, through autoresets at different steps, and the N envs' frames reach
the server together (one concurrent round, batched), not one after another."""

from __future__ import annotations

import json
import threading
import time
import typing

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from conftest import EngineWrapper, moving_square, running_server, with_engine
from dream2reward_client import RewardClient
from dream2reward_client.camera import FRAME, GridCamera
from dream2reward_client.gym import Dream2RewardWrapper
from dream2reward_client.vector import Dream2RewardVectorWrapper

TASK = "push the square"
FPS = 10.0  # the tiny model's grid; the envs run at 30 Hz: a grid frame every 3 steps


class Slide(gym.Env):
    """A 30 Hz env of `steps` steps rendering its own moving square (seed) at each step."""

    metadata: typing.ClassVar[dict] = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"
    dt = 1 / 30
    observation_space = gym.spaces.Discrete(1)
    action_space = gym.spaces.Discrete(1)

    def __init__(self, steps: int, seed: int):
        self.steps, self.frames, self.t = steps, moving_square(40, seed=seed), 0
        self.rendered = 0

    def reset(self, seed=None, options=None):
        self.t = 0
        return 0, {}

    def step(self, action):
        self.t += 1
        return 0, 1.0, self.t >= self.steps, False, {}

    def render(self):
        self.rendered += 1
        return self.frames[self.t // 3]


LENGTHS = (9, 14, 20)  # episodes end at different steps, so autoresets do too


def expected(tiny_model, env: Slide, vector_steps: int, reset_step: bool) -> list[float]:
    """What one env earns over `vector_steps` steps: its episodes scored alone, offline; with
    NEXT_STEP autoreset one extra step (reward 0) between episodes."""
    off = tiny_model.score_episode(env.frames[: env.steps // 3 + 1], TASK).raw
    episode = [off[k // 3] if k >= 6 else 0.0 for k in range(1, env.steps + 1)]
    out: list[float] = []
    while len(out) < vector_steps:
        out += episode + ([0.0] if reset_step else [])
    return out[:vector_steps]


def make_envs(lengths=LENGTHS):
    return [lambda n=n, i=i: GridCamera(Slide(n, seed=i), FPS) for i, n in enumerate(lengths)]


@pytest.fixture(scope="module")
def server(tiny_model):
    with running_server(tiny_model) as s:
        yield s


@pytest.mark.parametrize("autoreset", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_gymnasium_vector_rewards_are_each_envs_own(server, tiny_model, autoreset):
    envs = SyncVectorEnv(make_envs(), autoreset_mode=autoreset)
    w = Dream2RewardVectorWrapper(envs, f"localhost:{server.port}", TASK, use="raw")
    _, infos = w.reset()
    assert FRAME not in infos and not infos["d2r"]["ready"].any() and infos["d2r"]["fresh"].all()
    rewards, fresh = [], []
    for _ in range(30):
        _, r, _, _, infos = w.step(np.zeros(3, int))
        rewards.append(r)
        fresh.append(infos["d2r"]["fresh"])
    w.close()
    rewards = np.array(rewards)
    subs = [e.unwrapped for e in envs.envs]
    for i, env in enumerate(subs):
        want = expected(tiny_model, env, 30, autoreset == AutoresetMode.NEXT_STEP)
        assert rewards[:, i].tolist() == want, i  # bitwise
    assert np.array(fresh)[:6, 0].tolist() == [False, False, True] * 2
    renders = sum(e.renders for e in envs.envs)
    assert renders < 30 * 3 / 2  # about one step in three renders


@pytest.mark.parametrize("monitor", [False, True])
def test_sb3_vec_env_rewards_are_each_envs_own(server, tiny_model, monitor):
    """Also with a VecEnvWrapper in between (VecMonitor keeps reset_infos of its own, empty):
    the reset frames are read from the VecEnv under it."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    from dream2reward_client.sb3 import RewardVecEnv

    base = DummyVecEnv(make_envs())
    inner = VecMonitor(base) if monitor else base
    venv = RewardVecEnv(inner, f"localhost:{server.port}", TASK, use="raw")
    venv.reset()
    assert FRAME not in venv.reset_infos[0]
    rewards = []
    for _ in range(30):
        _, r, _, infos = venv.step(np.zeros(3, int))
        rewards.append(r)
        assert all(FRAME not in i for i in infos) and "d2r" in infos[0]
    venv.close()
    rewards = np.array(rewards)
    for i, env in enumerate(e.unwrapped for e in base.envs):
        want = np.float32(expected(tiny_model, env, 30, reset_step=False))
        assert np.array_equal(rewards[:, i], want), i


def test_a_reset_info_drops_its_frame_at_the_next_step():
    """SB3's SubprocVecEnv resends the last reset info with every step: it must not carry a
    frame each time."""
    env = GridCamera(Slide(9, seed=0), FPS)
    _, info = env.reset()
    assert FRAME in info
    env.step(0)
    assert FRAME not in info


def test_sub_envs_without_grid_camera_are_refused(server):
    envs = SyncVectorEnv([lambda: Slide(9, seed=0)])
    with pytest.raises(ValueError, match="GridCamera"):
        Dream2RewardVectorWrapper(envs, f"localhost:{server.port}", TASK, use="raw")


class SlowEncoder(EngineWrapper):
    """Every encoder call takes 0.15 s longer; the call sizes are recorded."""

    def __init__(self, inner):
        super().__init__(inner)
        self.sizes: list[int] = []
        self.lock = threading.Lock()

    def encode(self, frames):
        with self.lock:
            self.sizes.append(len(frames))
        time.sleep(0.15)
        return super().encode(frames)


def test_n_envs_cost_about_one_round_trip_not_n(tiny_model):
    """With a slow encoder, 4 serial wrappers pay 4 encoder calls a step; the vector wrapper's
    4 frames arrive together and are encoded in batches."""
    slow = SlowEncoder(tiny_model.engine)
    steps = 6  # two grid frames per env after reset
    with running_server(with_engine(tiny_model, slow)) as srv:
        target = f"localhost:{srv.port}"
        with RewardClient(target) as client:
            serial = [
                Dream2RewardWrapper(Slide(40, seed=i), client, TASK, use="raw") for i in range(4)
            ]
            for w in serial:
                w.reset()
            slow.sizes.clear()
            t0 = time.perf_counter()
            for _ in range(steps):
                for w in serial:
                    w.step(0)
            serial_s = time.perf_counter() - t0
            assert slow.sizes and set(slow.sizes) == {1}
            for w in serial:
                w.close()
        envs = SyncVectorEnv(make_envs((40,) * 4))
        w = Dream2RewardVectorWrapper(envs, target, TASK, use="raw")
        w.reset()
        slow.sizes.clear()
        t0 = time.perf_counter()
        for _ in range(steps):
            w.step(np.zeros(4, int))
        vector_s = time.perf_counter() - t0
        w.close()
    assert max(slow.sizes) >= 2 and len(slow.sizes) < 8  # 8 frames in fewer calls
    assert vector_s < 0.75 * serial_s, (vector_s, serial_s)


def test_a_grid_camera_for_another_grid_rate_is_refused(server):
    envs = SyncVectorEnv([lambda: GridCamera(Slide(9, seed=0), fps=26.7)])
    with pytest.raises(ValueError, match=r"26.7 fps grid.*10 fps.*client.info\(\).fps"):
        Dream2RewardVectorWrapper(envs, f"localhost:{server.port}", TASK, use="raw")


def test_the_steps_per_second_benchmark_runs(server, tmp_path, capsys):
    from dream2reward.benchmarks import vector_env

    out = tmp_path / "vector.json"
    args = ["--target", f"localhost:{server.port}", "--envs", "1", "2", "--steps", "4"]
    vector_env.main([*args, "--json", str(out)])
    assert "serial steps/s" in capsys.readouterr().out
    rows = json.loads(out.read_text())["rows"]
    assert [r["envs"] for r in rows] == [1, 2] and all(r["vectorised"] > 0 for r in rows)


def test_a_fork_after_a_stream_pool_ran_warns_with_the_spawn_remedy():
    """gRPC threads and fork do not mix: a fork (AsyncVectorEnv's default) after a pool has
    run warns, naming context='spawn', rather than leaving a silently hung worker."""
    import os

    from dream2reward_client.stream_pool import StreamPool

    StreamPool("localhost:1").close()  # no server needed: the pool has started its threads
    with pytest.warns(RuntimeWarning, match="context='spawn'"):
        pid = os.fork()
        if pid == 0:  # the child leaves at once
            os._exit(0)
    os.waitpid(pid, 0)
