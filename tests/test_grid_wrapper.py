"""The grid-aware Gymnasium wrapper: only grid frames are rendered and sent, the steps between
get the held (or spread) grid reward, and the rewards equal offline scoring of those frames."""

from __future__ import annotations

import json
import shutil
import typing

import gymnasium as gym
import numpy as np
import pytest

from conftest import moving_square, running_server
from dream2reward.model.grid import GridClock
from dream2reward_client import RewardClient, RewardServerError
from dream2reward_client.grid import StepGrid
from dream2reward_client.gym import Dream2RewardWrapper
from dream2reward_client.types import ViewMismatchError
from dream2reward_client.view import TrainingView, View

TASK = "push the square"
FRAMES = moving_square(40)
METAWORLD_FPS = 26.666666666666664  # the default model's grid (config.json)


class Slide(gym.Env):
    """A 30 Hz env whose render is the moving square at its step (3 steps a 10 fps grid step)."""

    metadata: typing.ClassVar[dict] = {"render_modes": ["rgb_array"]}
    render_mode = "rgb_array"
    observation_space = gym.spaces.Discrete(1)
    action_space = gym.spaces.Discrete(1)

    def __init__(self, dt: float = 1 / 30, steps: int = 30):
        self.dt, self.steps, self.t = dt, steps, 0
        self.rendered: list[int] = []

    def reset(self, seed=None, options=None):
        self.t = 0
        return 0, {}

    def step(self, action):
        self.t += 1
        return 0, 1.0, self.t >= self.steps, False, {}

    def render(self):
        self.rendered.append(self.t)
        return FRAMES[self.t // 3] if self.dt < 0.05 else FRAMES[self.t]


@pytest.fixture(scope="module")
def server(tiny_model):
    with running_server(tiny_model) as s:
        yield s


@pytest.fixture
def client(server):
    with RewardClient(f"localhost:{server.port}") as c:
        yield c


@pytest.mark.parametrize(
    ("dt", "fps"),
    [(0.0125, METAWORLD_FPS), (1 / 30, METAWORLD_FPS), (0.1, METAWORLD_FPS), (1 / 30, 10.0)],
)
def test_grid_frames_are_the_ones_the_server_places_and_each_grid_step_gets_one(dt, fps):
    grid = StepGrid(dt, fps)
    clock = GridClock(fps)
    frames = [k for k in range(200) if grid.on_grid(k)]
    steps = [clock.place(grid.time(k)).step for k in frames]
    assert None not in steps and steps == [grid.grid_step(k) for k in frames]
    if dt < 1 / fps:  # a faster env: every grid step has exactly its nearest env step
        assert steps == list(range(len(steps)))
        for g, k in enumerate(frames):
            assert abs(grid.time(k) - g / fps) <= dt / 2 + 1e-12
    else:  # a slower env: every step is a grid frame
        assert frames == list(range(200))
    assert [grid.span(k) for k in frames[:-1]] == list(np.diff(frames))


def test_metaworld_rate_renders_every_third_step_on_the_default_grid():
    grid = StepGrid(0.0125, METAWORLD_FPS)
    assert [k for k in range(13) if grid.on_grid(k)] == [0, 3, 6, 9, 12]
    assert grid.span(0) == 3


def test_the_wrappers_take_an_address_like_the_vector_ones_and_limits_read_as_attributes(server):
    """Dream2RewardWrapper(env, "host:port", task) and GridCamera(env, "host:port") as the vector
    and SB3 wrappers take an address (issue 45); info().limits.max_sessions like info().fps."""
    from dream2reward_client.camera import GridCamera

    addr = f"localhost:{server.port}"
    w = Dream2RewardWrapper(Slide(), addr, TASK, use="raw")
    w.reset()
    w.step(0)
    assert w.client.target == addr and w._owned
    w.close()
    with RewardClient(addr) as c:
        info = c.info()
        assert GridCamera(Slide(), addr).d2r_grid.fps == info.fps
        assert info.limits.max_sessions == info.limits["max_sessions"] > 0
        with pytest.raises(AttributeError, match="no limit 'max_sesions'"):
            _ = info.limits.max_sesions
        assert info.reward.eps_num == info.reward["eps_num"] > 0  # typed like the limits
        with pytest.raises(AttributeError, match="no reward constant 'tau'"):
            _ = info.reward.tau


@pytest.mark.parametrize("between", ["hold", "spread"])
def test_wrapper_renders_grid_frames_only_and_rewards_equal_offline(client, tiny_model, between):
    env = Slide()
    w = Dream2RewardWrapper(env, client, TASK, use="raw", between=between)
    _, info = w.reset()
    assert not info["d2r"]["ready"] and info["d2r"]["fresh"]
    rewards, infos, done = [], [], False
    while not done:
        _, r, term, trunc, info = w.step(0)
        rewards.append(r)
        infos.append(info)
        done = term or trunc
    w.close()
    assert env.rendered == list(range(0, 31, 3))  # 11 grid frames for 31 env steps
    assert [i["d2r"]["fresh"] for i in infos] == [k % 3 == 0 for k in range(1, 31)]
    off = tiny_model.score_episode(FRAMES[:11], TASK).raw  # the grid frames, offline
    held = [off[k // 3] if k >= 6 else 0.0 for k in range(1, 31)]  # h = 2 grid steps
    expect = held if between == "hold" else [r / 3 if r else r for r in held]
    assert rewards == expect  # bitwise
    assert infos[-1]["d2r"]["raw"] == off[10] and infos[-1]["env_reward"] == 1.0


def test_normalized_is_the_default_and_needs_a_calibrated_model(client, tiny_ckpt, tmp_path):
    with pytest.raises(RewardServerError, match=r"not calibrated.*use=.raw."):
        Dream2RewardWrapper(Slide(), client, TASK)
    ckpt = tmp_path / "calibrated"
    shutil.copytree(tiny_ckpt, ckpt)
    (ckpt / "calibration.json").write_text(json.dumps({"*": {"mu": 0.1, "sigma": 0.5}}))
    from dream2reward import RewardModel

    model = RewardModel.load(ckpt)
    with running_server(model) as srv, RewardClient(f"localhost:{srv.port}") as c:
        w = Dream2RewardWrapper(Slide(dt=0.1, steps=8), c, TASK, mode="add", scale=2.0)
        w.reset()
        rewards = [w.step(0)[1] for _ in range(8)]
        w.close()
    off = model.score_episode(FRAMES[:9], TASK)
    assert rewards == [1.0, *(1.0 + 2.0 * x for x in off.normalized[2:9])]


def test_training_view_checks_say_how_to_fix_the_env():
    mw = TrainingView(camera="corner", upright=True, size=(224, 224), min_side=128)
    assert mw.problems(View("corner", True), 224, 224) == []
    [camera] = mw.problems(View("topview", True), 224, 224)
    assert "camera_name='corner'" in camera
    [flip] = mw.problems(View("corner", False), 224, 224)
    assert "upside down" in flip and "flip=True" in flip
    [size] = mw.problems(View("corner", True), 480, 480)
    assert "width=224, height=224" in size
    generic = TrainingView(min_side=128)
    assert generic.problems(View(), 640, 480) == []
    [small] = generic.problems(View(), 64, 64)
    assert "at least 128x128" in small
    with pytest.raises(ViewMismatchError, match="on_mismatch='warn'") as e:
        mw.check(View("corner", False), 480, 640, "raise")
    assert isinstance(e.value, RewardServerError) and isinstance(e.value, ValueError)
    with pytest.warns(UserWarning, match="upside down"):
        mw.check(View("corner", False), 224, 224, "warn")
    mw.check(View("corner", False), 224, 224, "ignore")


def test_small_frames_are_refused_on_reset(client):
    class Tiny(Slide):
        def render(self):
            return FRAMES[0][:32, :32]

    w = Dream2RewardWrapper(Tiny(), client, TASK, use="raw")
    with pytest.raises(ViewMismatchError, match="smaller than the model's 64 px"):
        w.reset()


class Recording(gym.Wrapper):
    """Keeps every frame the env renders."""

    def __init__(self, env):
        super().__init__(env)
        self.frames: list[np.ndarray] = []

    def render(self):
        self.frames.append(np.array(self.env.render()))
        return self.frames[-1]


@pytest.mark.sim
def test_metaworld_renders_grid_frames_only_flipped_and_checked(client, tiny_model):
    """Meta-World at 80 Hz on the tiny model's 10 fps grid: one frame every 8 env steps, from
    the corner camera, flipped upright; the rewards equal offline scoring of those frames. A
    wrong camera or orientation is refused on reset, saying how to fix the env."""
    import metaworld  # noqa: F401 - registers the envs

    expect = TrainingView(camera="corner", upright=True, size=(64, 64), min_side=64)

    def make(**kw):
        env = gym.make("Meta-World/MT1", env_name="reach-v3", render_mode="rgb_array", **kw)
        return Recording(env)

    for kw, flip, message in [
        ({}, None, "camera_name='corner'"),
        ({"camera_name": "corner"}, False, "upside down"),
    ]:
        w = Dream2RewardWrapper(
            make(width=64, height=64, **kw), client, TASK, use="raw", flip=flip, expect=expect
        )
        with pytest.raises(ViewMismatchError, match=message):
            w.reset(seed=0)
        w.close()
    env = make(camera_name="corner", width=64, height=64)
    w = Dream2RewardWrapper(env, client, TASK, use="raw", expect=expect)
    assert w.env.d2r_view == View("corner", True)
    w.reset(seed=0)
    rewards = [w.step(env.action_space.sample())[1] for _ in range(24)]
    w.close()
    assert len(env.frames) == 4  # env steps 0, 8, 16, 24
    upright = np.stack([f[::-1] for f in env.frames])
    off = tiny_model.score_episode(upright, TASK).raw
    assert rewards == [0.0] * 15 + [off[2]] * 8 + [off[3]]
