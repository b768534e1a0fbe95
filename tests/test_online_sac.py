"""The online SAC runs of issue 44: a run resumes from its checkpoint without losing or doubling
an episode, its summary is the final block (never the best), and the report tabulates it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from example_module import example_module

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "online_sac"


episodes = example_module("online_sac", "episodes")
report = example_module("online_sac", "report")


def _rows(success: list[bool], every: int = 100) -> list[dict]:
    return [
        {"env_steps": every * (k + 1), "success": s, "return": float(k), "env_return": 2.0 * k}
        for k, s in enumerate(success)
    ]


def test_the_final_block_is_the_end_of_the_run_not_its_best():
    rows = _rows([False, True, True, True, True, True, True, True, False, True])  # 1000 steps
    block = episodes.final_block(rows, 1000, 0.2)  # episodes ending after step 800
    assert block == {"from": 800, "episodes": 2, "success": 0.5, "env_return": 17.0, "return": 8.5}
    assert episodes.final_block([], 1000, 0.2)["success"] is None


def test_the_tally_sums_each_envs_episode_and_starts_again_when_it_is_done():
    tally = episodes.Tally(2)
    infos = [{"env_reward": 1.0}, {"env_reward": 2.0, "success": 1.0}]
    assert tally.step(np.array([0.5, 1.0]), infos, [False, False]) == []
    rows = tally.step(
        np.array([0.5, 1.0]), [{"env_reward": 1.0}, {"env_reward": 2.0}], [True, False]
    )
    assert rows == [{"return": 1.0, "env_return": 2.0, "success": False}]
    rows = tally.step(np.array([3.0, 1.0]), infos, [True, True])
    assert rows == [
        {"return": 3.0, "env_return": 1.0, "success": False},  # env 0's new episode only
        {"return": 3.0, "env_return": 6.0, "success": True},  # success at any step
    ]


def test_the_success_curve_is_the_rate_of_the_episodes_ending_in_each_block():
    rows = [*_rows([False, True, True, True]), {"env_steps": 700, "success": True}]
    x, y = episodes.success_curve(rows, 200, 800)
    assert x.tolist() == [200, 400, 600, 800]
    assert y[:2].tolist() == [0.5, 1.0] and np.isnan(y[2]) and y[3] == 1.0


def test_the_report_reads_each_runs_final_block(tmp_path):
    for seed, final in ((0, 0.5), (1, 1.0)):
        run = tmp_path / f"reach-v3-d2r-{seed}"
        run.mkdir()
        rows = _rows([True] * 8 + [final == 1.0, True])
        (run / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
        summary = {"task": "reach-v3", "reward": "d2r", "seed": seed, "env_steps": 1000}
        (run / "summary.json").write_text(json.dumps({**summary, "final_success": final}))
    assert report.main([str(tmp_path)]) == 0
    table = (tmp_path / "summary.md").read_text()
    assert "| SAC + Dream2Reward (served) | 0.75 (0.50 1.00; 1k) |" in table
    assert "sparse" not in table and (tmp_path / "curves.png").stat().st_size > 0


def test_the_report_tells_a_running_run_and_a_fast_render_apart(tmp_path):
    """A run still going shows its steps of its target; fast-render runs get their own row."""
    for name, extra in (("d2r-0", {"target_steps": 100_000}), ("fast-0", {"fast_render": True})):
        run = tmp_path / f"reach-v3-{name}"
        run.mkdir()
        (run / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in _rows([True])))
        summary = {"task": "reach-v3", "reward": "d2r", "seed": 0, "env_steps": 12_000}
        (run / "summary.json").write_text(json.dumps({**summary, "final_success": 1.0, **extra}))
    assert report.main([str(tmp_path)]) == 0
    table = (tmp_path / "summary.md").read_text()
    assert "| SAC + Dream2Reward (served) | 1.00 (1.00; 12k of 100k) |" in table
    assert "| SAC + Dream2Reward (served), fast render | 1.00 (1.00; 12k) |" in table


def test_publish_copies_each_runs_logs_up_to_its_checkpoint_and_never_the_checkpoint(tmp_path):
    run = tmp_path / "runs" / "reach-v3-d2r-0"
    (run / "checkpoint").mkdir(parents=True)
    (run / "checkpoint" / "model-200.zip").write_bytes(b"model")
    (run / "episodes.jsonl").write_text("".join(json.dumps(r) + "\n" for r in _rows([True] * 3)))
    summary = {"task": "reach-v3", "reward": "d2r", "seed": 0, "env_steps": 200}
    (run / "summary.json").write_text(json.dumps({**summary, "final_success": 1.0}))
    assert report.main([str(tmp_path / "runs"), "--publish", str(tmp_path / "pub")]) == 0
    copied = tmp_path / "pub" / "runs" / "reach-v3-d2r-0"
    assert sorted(f.name for f in copied.iterdir()) == ["episodes.jsonl", "summary.json"]
    assert [r["env_steps"] for r in episodes.read_episodes(copied / "episodes.jsonl")] == [100, 200]
    assert (tmp_path / "pub" / "summary.md").exists() and (tmp_path / "pub" / "curves.png").exists()


def test_one_run_at_a_time_writes_a_folder(tmp_path):
    run = example_module("online_sac", "run")
    held = run.hold(tmp_path)
    with pytest.raises(SystemExit, match="being written by another run"):
        run.hold(tmp_path)
    held.close()  # the first run ended: the folder is free again
    run.hold(tmp_path).close()


@pytest.mark.sim
def test_a_fast_render_drops_shadows_and_reflections_only_when_asked():
    pytest.importorskip("metaworld")
    import mujoco

    run = example_module("online_sac", "run")
    frames = []
    for fast in (False, True):
        env = run.make_env("reach-v3", 64, 10, render=True, fast_render=fast)
        env.reset(seed=0)
        flags = env.unwrapped.mujoco_renderer._get_viewer("rgb_array").scn.flags
        assert flags[mujoco.mjtRndFlag.mjRND_SHADOW] == (not fast)
        frames.append(env.render().astype(int))
        env.close()
    assert frames[0].shape == frames[1].shape == (64, 64, 3)
    assert np.abs(frames[0] - frames[1]).mean() > 1  # another lighting, the same scene


@pytest.mark.sim
def test_a_killed_run_resumes_from_its_checkpoint(tmp_path):
    """Two chunks, then a longer run on the same folder: it resumes (no third fresh start), the
    row a killed chunk wrote after the checkpoint is dropped, and every episode is there once."""
    pytest.importorskip("metaworld")
    out = tmp_path / "run"
    flags = ["--reward", "sparse", "--chunk", "40", "--horizon", "20", "--learning-starts", "20"]

    def run(steps: int) -> str:
        cmd = [sys.executable, str(EXAMPLE / "run.py"), *flags, "--steps", str(steps)]
        done = subprocess.run([*cmd, "--out", str(out)], capture_output=True, text=True, cwd=ROOT)
        assert done.returncode == 0, done.stderr[-2000:]
        return done.stdout

    assert "resuming" not in run(80)
    state = json.loads((out / "checkpoint" / "state.json").read_text())
    assert state["env_steps"] == 80
    with (out / "episodes.jsonl").open("a") as f:  # as if a third chunk died after one episode
        f.write(json.dumps({"env_steps": 100, "success": False, "return": 0, "env_return": 0}))
        f.write("\n")
    assert "resuming" in run(120)
    rows = episodes.read_episodes(out / "episodes.jsonl")
    assert [r["env_steps"] for r in rows] == [40, 40, 80, 80, 120, 120]  # 2 envs, 20-step episodes
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] == 120 and summary["reward"] == "sparse"
    assert "resuming" not in run(120)  # done: only the summary is written again
    assert sorted(f.name for f in (out / "checkpoint").iterdir()) == [
        "model-120.zip", "replay-120.pkl", "state.json"
    ]  # fmt: skip
    flags[1] = "shaped"  # the same folder, another run: refused, not resumed
    cmd = [sys.executable, str(EXAMPLE / "run.py"), *flags, "--steps", "160", "--out", str(out)]
    other = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    assert other.returncode != 0 and "holds another run" in other.stderr


@pytest.mark.sim
def test_the_grid_runs_every_reward_and_goes_on_where_it_stopped(tiny_model, tmp_path):
    """grid.sh with tiny flags against a real server: a run per reward, then the report; run
    again, every run is found done (resumed, not restarted) and the table is the same."""
    pytest.importorskip("metaworld")
    import os

    from conftest import running_server

    flags = "--chunk 40 --horizon 20 --learning-starts 20 --size 64 --use raw"  # uncalibrated
    with running_server(tiny_model) as srv:
        env = {
            **os.environ,
            "TASKS": "reach-v3",
            "SEEDS": "0",
            "STEPS": "40",
            "OUT": str(tmp_path),
            "TARGET": f"127.0.0.1:{srv.port}",
            "EXTRA": flags,
            "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
        }
        cmd = ["bash", str(EXAMPLE / "grid.sh")]
        first = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
        assert first.returncode == 0 and "failed" not in first.stdout, first.stdout[-3000:]
        table = (tmp_path / "summary.md").read_text()
        again = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    assert again.returncode == 0 and (tmp_path / "summary.md").read_text() == table
    for reward in ("d2r", "sparse", "shaped"):
        summary = json.loads((tmp_path / f"reach-v3-{reward}-0" / "summary.json").read_text())
        assert summary["env_steps"] == 40 and summary["reward"] == reward
        assert "resuming" not in (tmp_path / f"reach-v3-{reward}-0" / "log.txt").read_text()
    assert "Dream2Reward (served) |" in table and "success flag (sparse) |" in table


ONLINE = ROOT / "docs" / "rl" / "online-v8"


def test_the_committed_online_table_is_its_runs_final_blocks(tmp_path):
    """docs/rl/online-v8/summary.md is report.py's table of the committed runs: each run's
    summary is its episodes' final block, and the table is those summaries."""
    runs = report.load(ONLINE / "runs")
    assert runs, "no committed online runs"
    for r in runs:
        block = episodes.final_block(r["rows"], r["env_steps"], 0.1)
        assert block["success"] == r["final_success"], r["task"]
        assert block["episodes"] == r["final_episodes"]
    assert report.table(runs) in (ONLINE / "summary.md").read_text()


@pytest.mark.sim
def test_the_expert_reference_drives_the_runs_envs_with_the_scripted_policy(tiny_model):
    pytest.importorskip("metaworld")
    from conftest import running_server

    expert = example_module("online_sac", "expert_return")
    assert type(expert.policy_for("drawer-close-v3")).__name__ == "SawyerDrawerCloseV3Policy"
    with running_server(tiny_model) as srv:
        flags = ["--episodes", "3", "--horizon", "12", "--size", "64", "--use", "raw"]
        cmd = [sys.executable, str(EXAMPLE / "expert_return.py"), *flags]
        done = subprocess.run(
            [*cmd, "--target", f"127.0.0.1:{srv.port}"], capture_output=True, text=True, cwd=ROOT
        )
    assert done.returncode == 0, done.stderr[-2000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["episodes"] == len(out["each"]) == 3 and out["task"] == "reach-v3"
    assert out["env_return"] == pytest.approx(np.mean([e["env_return"] for e in out["each"]]), 1e-3)


@pytest.mark.sim
def test_each_env_of_a_run_draws_its_own_configurations():
    """One MT1 seed for every env would give each env the same goal at every reset."""
    pytest.importorskip("metaworld")
    run = example_module("online_sac", "run")
    args = run.parse(["--reward", "sparse", "--out", "unused", "--horizon", "5"])
    venv = run.vec_env(args, render=False)
    try:
        goals = [venv.reset()[:, -3:].copy()]
        for _ in range(5):
            obs, _, dones, infos = venv.step(np.zeros((2, 4)))
        assert dones.all()
        goals.append(np.stack([i["terminal_observation"][-3:] for i in infos]))
        goals.append(obs[:, -3:].copy())  # the next episode's goals
    finally:
        venv.close()
    for g in goals[::2]:
        assert not np.allclose(g[0], g[1])


def test_the_readme_quotes_the_committed_online_runs():
    readme = " ".join((ROOT / "README.md").read_text().split())
    final = {
        reward: json.loads((ONLINE / "runs" / f"reach-v3-{reward}-0" / "summary.json").read_text())
        for reward in ("d2r", "sparse", "shaped")
    }
    assert all(s["env_steps"] == s["target_steps"] for s in final.values())  # finished runs
    said = "success {d2r:.2f} with the served reward, sparse flag {sparse:.2f}, shaped {shaped:.2f}"
    assert said.format(**{k: s["final_success"] for k, s in final.items()}) in readme


def test_the_guide_quotes_the_committed_online_runs():
    """The guide's reach-v3 table and the 10k-block figures beside it are the committed runs'."""
    guide = " ".join((ROOT / "docs" / "guide" / "rl.md").read_text().split())
    for reward in ("d2r", "sparse", "shaped"):
        s = json.loads((ONLINE / "runs" / f"reach-v3-{reward}-0" / "summary.json").read_text())
        cell = f"| {s['final_success']:.2f} ({s['final_episodes']} episodes) | "
        assert cell + f"{s['final_env_return']:.0f} |" in guide, reward
        if reward != "sparse":  # the pace it quotes (the sparse run shared its cores)
            assert f"{s['env_steps_per_s']:.{1 if reward == 'd2r' else 0}f} env steps/s" in guide
    d2r = json.loads((ONLINE / "runs" / "reach-v3-d2r-0" / "summary.json").read_text())
    shares = (d2r["share_env"], d2r["share_sac"], d2r["share_reward"])
    said = "the env and its frames {:.0%} of the wall time, SAC's updates {:.0%}, the "
    said += "reward's round trip {:.0%}"
    assert said.format(*shares).replace("%", " %") in guide
    rows = episodes.read_episodes(ONLINE / "runs" / "reach-v3-d2r-0" / "episodes.jsonl")
    blocks = [
        [r for r in rows if k < r["env_steps"] <= k + 10_000] for k in range(0, 100_000, 10_000)
    ]

    def mean(block, key):
        return np.mean([r[key] for r in block])

    first, last = blocks[0], blocks[-1]
    said = f"rises from {mean(first, 'return'):.0f} "
    assert (
        said.replace("-", "−") in guide
        and f"to {mean(last, 'return'):.0f},".replace("-", "−") in guide
    )
    assert f"({mean(first, 'env_return'):.0f} → {mean(last, 'env_return'):.0f})" in guide
    first_win = next(r["env_steps"] for r in rows if r["success"])
    assert f"episodes succeed from {first_win // 1000}k steps on" in guide
    late = [mean(b, "success") for b in blocks[4:]]
    assert f"stays at {min(late):.2f}–{max(late):.2f} per 10k block" in guide


def test_the_guide_quotes_the_committed_expert_reference():
    guide = " ".join((ROOT / "docs" / "guide" / "rl.md").read_text().split())
    e = json.loads((ONLINE / "expert-reach-v3.json").read_text())
    each = [x["return"] for x in e["each"]]
    said = f"gets a return of {e['return']:.0f} ({min(each):.0f} to {max(each):+.0f} over its "
    assert said.replace("-", "−") + f"{e['episodes']} episodes)" in guide
    assert e["success"] == 1.0 and "succeeds in every one" in guide
