"""Datasets for offline RL: episodes carry their env steps, `d2r label` gives every env step a
reward by the Gym wrappers' own rule, and `--minari` writes a Minari dataset that reads back."""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from conftest import moving_square, train_tiny_baseline
from dream2reward.cli.main import main
from dream2reward.data.dataset import Dataset, DatasetWriter
from dream2reward.data.episode import Episode
from dream2reward.data.steps import Steps
from dream2reward.data.video import write_mp4
from dream2reward.foundations.errors import DataError, InputError
from dream2reward.offline.step_rewards import step_rewards
from dream2reward_client.grid import StepGrid
from dream2reward_client.step_reward import RewardSettings, StepRewards
from dream2reward_client.types import FrameResult

TASK = "push the square"


def steps_of(n: int, seed: int = 0, dt: float = 0.1 / 3) -> Steps:
    """n env steps at 30 Hz (3 a 10 fps frame) with random observations and actions."""
    rng = np.random.default_rng(seed)
    done = np.zeros(n, bool)
    done[-1] = True
    return Steps(
        observations=rng.normal(size=(n + 1, 5)).astype(np.float32),
        actions=rng.uniform(-1, 1, (n, 2)),
        timestamps=np.arange(n + 1) * dt,
        terminations=np.zeros(n, bool),
        truncations=done,
        rewards=rng.normal(size=n),
        success=np.arange(n) > n // 2,
    )


def episode_with_steps(eid: str, frames: int = 12, seed: int = 0) -> Episode:
    return Episode(
        id=eid,
        task=TASK,
        frames=moving_square(frames, seed=seed),
        timestamps=np.arange(frames) * 0.1,
        success=True,
        steps=steps_of(3 * (frames - 1), seed),
    )


def test_steps_round_trip_through_the_dataset_and_are_checked(tmp_path):
    w = DatasetWriter(tmp_path / "d")
    w.add(episode_with_steps("a"))
    rec = Dataset(tmp_path / "d").records[0]
    assert rec.env_steps == 33
    back = Dataset(tmp_path / "d").load(rec).steps
    want = episode_with_steps("a").steps
    for name, arr in want.arrays().items():
        assert np.array_equal(back.arrays()[name], arr), name
    with pytest.raises(ValueError, match="observations of length 4"):
        Steps(np.zeros((3, 1)), np.zeros((3, 1)), np.arange(4.0), np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="strictly increasing"):
        Steps(np.zeros((3, 1)), np.zeros((2, 1)), np.zeros(3), np.zeros(2), np.zeros(2))
    arrays = want.arrays()
    del arrays["step_actions"]
    with pytest.raises(DataError, match="missing \\['step_actions'\\]"):
        Steps.from_arrays(arrays, "x.npz")


@settings(max_examples=60, deadline=None)
@given(
    frames=st.integers(1, 40),
    h=st.integers(1, 4),  # the reset frame never has a reward (h >= 1)
    between=st.sampled_from(["hold", "spread"]),
    seed=st.integers(0, 10_000),
)
def test_step_rewards_are_what_the_online_wrapper_gives(frames, h, between, seed):
    """Meta-World's 80 Hz steps on the default 26.7 fps grid: the offline rule gives every env
    step exactly the reward `Dream2RewardWrapper` returns online
    (client.step_reward.StepRewards)."""
    grid = StepGrid(dt=0.0125, fps=80 / 3)
    n_steps = 3 * (frames - 1) + int(np.random.default_rng(seed).integers(0, 3))
    values = np.random.default_rng(seed).normal(size=frames)
    valid = np.arange(frames) >= h
    cfg = RewardSettings(use="raw", between=between, not_ready_reward=-0.5)
    online, rewards = StepRewards(cfg, TASK), []
    for k in range(1, n_steps + 1):
        if grid.on_grid(k):
            g = k // 3
            ready = bool(valid[g])
            online.scored(_result(g, values[g] if ready else np.nan, ready), grid.span(k))
        rewards.append(online.reward())
    frame_times = np.array([grid.time(3 * g) for g in range(frames)])
    step_times = np.array([grid.time(k) for k in range(n_steps + 1)])
    offline, ready = step_rewards(frame_times, values, valid, step_times, between, -0.5)
    assert offline.tolist() == rewards
    assert ready.tolist() == [k >= 3 * h for k in range(1, n_steps + 1)]


def _result(index: int, raw: float, ready: bool) -> FrameResult:
    return FrameResult(
        index=index, ready=ready, raw=raw, angular=raw, magnitude=1.0, normalized=raw
    )


def test_label_refuses_a_stale_calibration_before_the_model_loads(tiny_ckpt, tmp_path, capsys):
    from dream2reward.model.calibration import Calibration

    ckpt = shutil.copytree(tiny_ckpt, tmp_path / "m")  # calibrated on another raw reward
    measured = {"weights": "000000000000", "progress": None, "config": {}}
    Calibration({"*": (0.1, 0.5)}, measured).save(ckpt / "calibration.json")
    DatasetWriter(tmp_path / "d").add(episode_with_steps("ep0"))
    args = ["label", "--model", str(ckpt), "--data", str(tmp_path / "d")]
    assert main([*args, "--out", str(tmp_path / "o")]) != 0
    err = capsys.readouterr().err
    assert "estimated on another raw reward" in err and "--step-reward raw" in err
    assert not (tmp_path / "o").exists()


def test_label_writes_step_rewards_and_a_minari_dataset(tiny_ckpt, tmp_path, monkeypatch, capsys):
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    w = DatasetWriter(tmp_path / "d")
    for i in range(3):
        w.add(episode_with_steps(f"ep{i}", frames=10 + i, seed=i))
    write_mp4(tmp_path / "d" / "clip.mp4", moving_square(8), fps=10)  # a video: no steps
    w.append(_video_record())
    base = ["label", "--model", str(tiny_ckpt), "--data", str(tmp_path / "d")]
    assert main([*base, "--out", str(tmp_path / "norm")]) != 0  # normalized needs calibration
    assert "no calibration for task 'push the square'" in capsys.readouterr().err
    assert not list((tmp_path / "norm").glob("*.npz"))
    # a --set that changes the reward drops any calibration: refused before the model loads
    assert main([*base, "--out", str(tmp_path / "set"), "--set", "eps_num=0.5"]) != 0
    assert "--set eps_num changes the reward" in capsys.readouterr().err
    assert not (tmp_path / "set").exists()
    if importlib.util.find_spec("ray"):  # the Ray path refuses it too, before any cluster
        from dream2reward.offline.ray_labeling import label_dataset_on_ray

        with pytest.raises(InputError, match="--set eps_num changes the reward"):
            ray_set = {"model": tiny_ckpt, "inference": {"eps_num": 0.5}}
            label_dataset_on_ray(tmp_path / "d", tmp_path / "set", "127.0.0.1:1", **ray_set)
    args = [*base, "--out", str(tmp_path / "l"), "--step-reward", "raw", "--between", "spread"]
    assert main([*args, "--minari", "tests/square/d2r-v0"]) == 0
    index = [json.loads(x) for x in (tmp_path / "l" / "index.jsonl").read_text().splitlines()]
    assert [r.get("env_steps") for r in index] == [27, 30, 33, None]
    data = minari.load_dataset("tests/square/d2r-v0")
    assert data.total_episodes == 3 and data.total_steps == 27 + 30 + 33
    ds = Dataset(tmp_path / "d")
    for ep, rec in zip(data.iterate_episodes(), ds.records[:3], strict=True):
        steps = ds.load(rec).steps
        with np.load(tmp_path / "l" / f"{rec.id}.npz") as z:
            assert np.array_equal(ep.rewards, z["step_reward"])
            assert np.array_equal(ep.infos["d2r_ready"][1:], z["step_ready"])
            raw = z["raw"][np.isfinite(z["raw"])]  # spread: the sum of the frames' rewards,
            want = raw[:-1].sum() + raw[-1] / 3  # the last frame's 3 steps cut to 1
            assert np.isclose(z["step_reward"].sum(), want)
        assert np.array_equal(ep.observations, steps.observations)
        assert np.array_equal(ep.actions, steps.actions)
        assert np.array_equal(ep.truncations, steps.truncations)
        assert np.array_equal(ep.infos["success"][1:], steps.success)
    assert data.spec.action_space.low.tolist() == [-1.0, -1.0]


def _video_record():
    from dream2reward.data.dataset import EpisodeRecord

    return EpisodeRecord(id="video", task=TASK, path="clip.mp4", success=True)


def test_label_with_a_baseline_and_one_minari_dataset_per_task(
    tiny_ckpt, tmp_path, monkeypatch, capsys
):
    """`--model` may be a baseline checkpoint (its native reward, `--step-reward raw`), and
    `{task}` in the Minari id gives one dataset per task, as offline-RL libraries expect."""
    minari = pytest.importorskip("minari")
    from dream2reward.model.reward_model import RewardModel
    from dream2reward.offline.minari_export import slug

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    w = DatasetWriter(tmp_path / "d")
    for i, task in enumerate([TASK, "Lift the Cube!", TASK]):
        ep = episode_with_steps(f"ep{i}", frames=10, seed=i)
        w.add(Episode(ep.id, task, ep.frames, ep.timestamps, True, steps=ep.steps), fps=10.0)
    vision = RewardModel.load(tiny_ckpt).config.vision
    progress = train_tiny_baseline(
        "progress", tmp_path / "d", tmp_path / "p", vision, tmp_path / "cache", steps=2
    )
    args = ["label", "--model", str(progress), "--data", str(tmp_path / "d"), "--out"]
    args += [str(tmp_path / "l"), "--step-reward", "raw", "--minari", "tests/{task}/progress-v0"]
    assert main(args) == 0
    assert slug("Lift the Cube!") == "lift-the-cube"
    per_task = {
        t: minari.load_dataset(f"tests/{t}/progress-v0")
        for t in ("push-the-square", "lift-the-cube")
    }
    assert [d.total_episodes for d in per_task.values()] == [2, 1]
    ep = next(per_task["lift-the-cube"].iterate_episodes())
    with np.load(tmp_path / "l" / "ep1.npz") as z:
        assert np.array_equal(ep.rewards, z["step_reward"])
        assert np.all((z["raw"][z["valid"]] >= 0) & (z["raw"][z["valid"]] <= 1))  # progress
    # a baseline is identified by its own files: another one is another labeller
    from dream2reward.baselines import scorer_digest
    from dream2reward.offline.labeller import MANIFEST

    record = json.loads((tmp_path / "l" / MANIFEST).read_text())
    assert record["digest"] == scorer_digest(progress) and record["inference"] == {}
    other = train_tiny_baseline(
        "progress", tmp_path / "d", tmp_path / "p2", vision, tmp_path / "cache", steps=3
    )
    assert scorer_digest(other) != scorer_digest(progress)
    capsys.readouterr()
    for ckpt, code, said in [
        (other, 2, f"(digest {scorer_digest(progress)}) there"),  # another labeller
        (shutil.copytree(progress, tmp_path / "p-copy"), 0, "labelled 0 episodes"),  # the same
    ]:
        again = ["label", "--model", str(ckpt), "--data", str(tmp_path / "d"), "--out"]
        assert main([*again, str(tmp_path / "l"), "--step-reward", "raw"]) == code
        assert said in capsys.readouterr()[code == 2]
    assert main([*again, str(tmp_path / "l2"), "--set", "eps_num=0.5"]) == 2
    assert "is a baseline: it has no inference settings" in capsys.readouterr().err


def test_robomimic_hdf5_steps_import_label_and_export(tiny_ckpt, tmp_path, monkeypatch):
    """A LIBERO / robomimic file with actions and low-dim obs becomes a Minari dataset: the
    robotics engineer's relabelling path (d2r data hdf5 -> d2r label --minari)."""
    h5py = pytest.importorskip("h5py")
    minari = pytest.importorskip("minari")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    rng = np.random.default_rng(0)
    with h5py.File(tmp_path / "demos.hdf5", "w") as f:
        for i, n in enumerate([9, 12]):
            g = f.create_group(f"data/demo_{i}")
            g["obs/agentview_rgb"] = moving_square(n, seed=i)[:, ::-1]
            for key, d in [("ee_pos", 3), ("gripper_states", 2)]:
                g[f"obs/{key}"] = rng.normal(size=(n, d))
                g[f"next_obs/{key}"] = rng.normal(size=(n, d))
            g["actions"] = rng.uniform(-1, 1, (n, 7))
            g["dones"] = np.arange(n) == n - 1
            g["rewards"] = (np.arange(n) == n - 1).astype(float)
        f["data"].attrs["problem_info"] = json.dumps({"language_instruction": TASK})
    data = str(tmp_path / "d")
    cmd = ["data", "hdf5", str(tmp_path / "demos.hdf5"), "--flip", "--fps", "10", "--out", data]
    assert main(cmd) == 0
    ds = Dataset(data)
    steps = ds.load(ds.records[1]).steps
    with h5py.File(tmp_path / "demos.hdf5") as f:
        g = f["data/demo_1"]
        want = np.concatenate([g["obs/ee_pos"][:], g["obs/gripper_states"][:]], axis=1)
        assert np.array_equal(steps.observations[:-1], want)  # keys in name order
        assert np.array_equal(steps.observations[-1, :3], g["next_obs/ee_pos"][-1])
    assert steps.terminations[-1] and not steps.truncations.any() and len(steps) == 12
    args = ["label", "--model", str(tiny_ckpt), "--data", data, "--out", str(tmp_path / "l")]
    assert main([*args, "--step-reward", "raw", "--minari", "libero/square-v0"]) == 0
    out = minari.load_dataset("libero/square-v0")
    assert out.total_episodes == 2 and out.total_steps == 21
    assert out.spec.action_space.shape == (7,) and out.spec.observation_space.shape == (5,)
    bad = ["data", "hdf5", str(tmp_path / "demos.hdf5"), "--state-keys", "joint_states"]
    assert main([*bad, "--out", str(tmp_path / "bad")]) != 0  # every demo skipped, said why


POOL_SCRIPT = """
import os, sys, time
sys.path.insert(0, sys.argv[1])
from concurrent.futures import ProcessPoolExecutor
from run import die_with_parent

def job(_):
    open(os.path.join(sys.argv[2], str(os.getpid())), "w").close()
    time.sleep(120)

if __name__ == "__main__":
    with ProcessPoolExecutor(2, initializer=die_with_parent) as pool:
        list(pool.map(job, range(2)))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="PR_SET_PDEATHSIG is Linux's")
def test_offline_rl_pool_workers_die_with_the_run(tmp_path):
    """examples/offline_rl/run.py: a run killed outright (SIGKILL) leaves no pool worker."""
    import os
    import signal
    import subprocess
    import time
    from pathlib import Path

    example = Path(__file__).resolve().parents[1] / "examples" / "offline_rl"
    (tmp_path / "pool.py").write_text(POOL_SCRIPT)
    marks = tmp_path / "pids"
    marks.mkdir()
    run = subprocess.Popen([sys.executable, str(tmp_path / "pool.py"), str(example), str(marks)])
    deadline = time.monotonic() + 120
    while len(list(marks.iterdir())) < 2 and time.monotonic() < deadline:
        assert run.poll() is None, "the pool script ended early"
        time.sleep(0.2)
    workers = [int(p.name) for p in marks.iterdir()]
    assert len(workers) == 2
    run.send_signal(signal.SIGKILL)
    run.wait()

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"

    deadline = time.monotonic() + 10
    while any(alive(p) for p in workers) and time.monotonic() < deadline:
        time.sleep(0.1)
    left = [p for p in workers if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"workers {left} outlived the run"


def test_eval_env_spec_needs_one_metaworld_task_with_known_seeds():
    """The spec: held-out MT1 configurations, the `fixed` protocol's horizon (else Meta-World's
    500), serialisable; gym.make of its JSON builds the env (no rendering: no OSMesa needed)."""
    gym = pytest.importorskip("gymnasium")
    from gymnasium.envs.registration import EnvSpec

    from dream2reward.data.dataset import EpisodeRecord
    from dream2reward.data.metaworld_env import ENTRY_POINT, eval_env_spec

    def rec(env: str | None, seed: int | None, steps: int = 150, protocol: str = "fixed"):
        extra = {"env": env, "seed": seed, "protocol": protocol}
        extra = {k: v for k, v in extra.items() if v is not None}
        return EpisodeRecord(id=f"{env}{seed}", task="t", path="p", env_steps=steps, **extra)

    spec = eval_env_spec([rec("door-open-v3", 9000), rec("door-open-v3", 9007, 120, "short")])
    assert spec.entry_point == ENTRY_POINT and spec.max_episode_steps == 150  # fixed's length
    assert spec.kwargs == {"env_name": "door-open-v3", "seed": 180 + 10}  # MT1 seed 180 held out
    assert eval_env_spec([rec("reach-v3", 7, 499, "short")]).max_episode_steps == 500
    assert eval_env_spec([rec("door-open-v3", 0), rec("reach-v3", 1)]) is None  # two tasks
    assert eval_env_spec([rec("door-open-v3", None)]) is None  # an older dataset: no seed
    assert eval_env_spec([_video_record()]) is None  # not Meta-World
    pytest.importorskip("metaworld")
    env = gym.make(EnvSpec.from_json(spec.to_json()))  # what recover_environment does
    try:
        obs, _ = env.reset(seed=0)
        assert obs.shape == (39,) and env.action_space.shape == (4,)
        for _ in range(150):
            *_, truncated, info = env.step(env.action_space.sample())
        assert truncated and "success" in info  # the spec's horizon
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.skipif(
    __import__("ctypes.util").util.find_library("OSMesa") is None,
    reason="needs OSMesa: apt-get install -y libosmesa6",
)
def test_minari_export_of_a_metaworld_task_recovers_its_eval_env(
    tiny_ckpt, tmp_path, monkeypatch, capsys
):
    """A one-task Meta-World dataset's Minari export names an evaluation env that gym.make
    builds on configurations the data did not use, with the data's observations and actions."""
    minari = pytest.importorskip("minari")
    pytest.importorskip("metaworld")
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    data = ["data", "metaworld", "--out", str(tmp_path / "mw"), "--tasks", "reach-v3"]
    data += ["--seeds-per-task", "1", "--seed-start", "7", "--modes", "expert"]
    data += ["--protocols", "fixed", "--episode-steps", "30", "--cameras", "3:48"]
    assert main(data) == 0
    label = ["label", "--model", str(tiny_ckpt), "--data", str(tmp_path / "mw"), "--out"]
    label += [str(tmp_path / "l"), "--step-reward", "raw", "--minari", "tests/{task}/d2r-v0"]
    assert main(label) == 0
    assert "  eval env: reach-v3 MT1 seed 10, 30 steps" in capsys.readouterr().out
    ds = minari.load_dataset("tests/reach-the-goal-position/d2r-v0")
    env = ds.recover_environment(eval_env=True)
    try:
        assert env.spec.kwargs["env_name"] == "reach-v3" and env.spec.kwargs["seed"] == 10
        assert env.spec.max_episode_steps == 30
        ep = next(ds.iterate_episodes())
        obs, _ = env.reset(seed=0)
        assert obs.shape == ep.observations.shape[1:] and env.action_space.shape == (4,)
        _, _, _, _, info = env.step(ep.actions[0])
        assert "success" in info
    finally:
        env.close()
    # the offline-RL example evaluates its policies on that env's configurations and horizon
    pytest.importorskip("torchrl")  # the example's IQL
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "examples" / "offline_rl" / "run.py"
    spec = importlib.util.spec_from_file_location("offline_rl_example", path)
    run = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(run)
    assert run.eval_protocol("tests", "reach-v3") == {"mt1_seed": 10, "horizon": 30}
    # a dataset without an evaluation env (a generic video dataset's export) is a worded exit
    plain = ["label", "--model", str(tiny_ckpt), "--data", str(tmp_path / "mw"), "--out"]
    plain += [str(tmp_path / "l2"), "--step-reward", "raw", "--minari", "plain/{task}/d2r-v0"]
    monkeypatch.setattr("dream2reward.data.metaworld_env.eval_env_spec", lambda records: None)
    assert main(plain) == 0
    with pytest.raises(SystemExit, match="names no Meta-World evaluation env"):
        run.eval_protocol("plain", "reach-v3")
