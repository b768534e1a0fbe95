"""Known answers for the pieces behind the README's RL figures (issue 44): the report reads the
final checkpoint (never the best), every committed offline summary is its results' final
checkpoint to the digit, filtered BC keeps the top episodes by return, rewards are
standardised per source, and success_rate counts the benchmark's success flag."""

from __future__ import annotations

import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from example_module import example_module

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "offline_rl"


report = example_module("offline_rl", "report")


def test_the_report_tabulates_the_final_checkpoint_not_the_best(tmp_path):
    rows = [  # IQL peaks at step 1 (1.0) and ends at step 2 (0.0 and 0.5)
        {"task": "reach-v3", "method": "d2r", "seed": s, "step": step, "episodes": 20,
         "success": (1.0 if step == 1 else 0.5 * s)}
        for s in (0, 1) for step in (1, 2)
    ]  # fmt: skip
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    report.write_report(tmp_path)
    table = (tmp_path / "summary.md").read_text()
    row = next(ln for ln in table.splitlines() if ln.startswith("| IQL + Dream2Reward"))
    assert (
        row == "| IQL + Dream2Reward (normalised) | 0.25 ± 0.25 | 0.25 [0.00, 0.50] | 0.00 0.50 |"
    )
    assert "after 2 gradient steps" in table


def test_the_report_pairs_seeds_across_tasks_whatever_the_row_order(tmp_path):
    """The mean column averages each seed's tasks: rows of a resumed run come in any order."""
    final = {("a-v3", 0): 1.0, ("a-v3", 1): 0.0, ("b-v3", 0): 0.5, ("b-v3", 1): 0.0}
    rows = [
        {"task": t, "method": "bc", "seed": s, "step": 5, "episodes": 20, "success": v}
        for (t, s), v in sorted(final.items(), key=lambda kv: (kv[0][1], kv[0][0] == "a-v3"))
    ]  # seed 0 of b before seed 0 of a, then seed 1
    (tmp_path / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    report.write_report(tmp_path)
    table = (tmp_path / "summary.md").read_text()
    row = next(ln for ln in table.splitlines() if ln.startswith("| behaviour cloning"))
    assert row.endswith("| 0.38 [0.00, 0.75] | 0.75 0.00 |"), row


@pytest.mark.parametrize("run", sorted(p.name for p in (ROOT / "docs/rl").glob("offline*")))
def test_each_committed_offline_summary_is_its_final_checkpoint(run, tmp_path):
    """Rebuilt from the committed results.jsonl, every table reads as committed: a summary
    made from another checkpoint, or edited by hand, fails here."""
    src = ROOT / "docs/rl" / run
    for name in ("results.jsonl", "data.json"):
        if (src / name).exists():
            shutil.copy(src / name, tmp_path / name)
    report.write_report(tmp_path)
    assert (tmp_path / "summary.md").read_text() == (src / "summary.md").read_text()
    last = max(json.loads(x)["step"] for x in (src / "results.jsonl").read_text().splitlines())
    assert f"after {last} gradient steps" in (src / "summary.md").read_text()


V8 = ROOT / "docs/rl/offline-v8"  # the served default's run (issue 44)
V8_METHODS = {"d2r", "paper", "heads", "sparse", "bc"}
V8_METHODS |= {"d2r-top", "paper-top", "heads-top", "sparse-top", "success-top"}


def test_the_served_models_run_has_every_method_and_seed_each_on_its_own_configurations():
    """Issue 44: every method in the same run, 5 seeds on each task, seed k evaluated on
    MT1(task, S + k) with S the data's evaluation seed."""
    rows = [json.loads(x) for x in (V8 / "results.jsonl").read_text().splitlines()]
    tasks = {r["task"] for r in rows}
    assert tasks == {"door-open-v3", "drawer-open-v3", "window-open-v3"}
    finals = {(r["task"], r["method"], r["seed"]) for r in rows if r["step"] == 5000}
    assert finals == {(t, m, s) for t in tasks for m in V8_METHODS for s in range(5)}
    base = json.loads((V8 / "data.json").read_text())
    for r in rows:
        assert r["mt1_seed"] == base[r["task"]]["eval_env"]["mt1_seed"] + r["seed"], r


def _mean_cell(summary: str, label: str) -> str:
    row = next(ln for ln in summary.splitlines() if ln.startswith(f"| {label} |"))
    return row.split(" | ")[-2]  # "m [lo, hi]"


def test_the_readme_quotes_the_served_models_run():
    """The README's RL figures are the committed v8 run's means (a stale or hand-edited figure
    fails here)."""
    summary = (V8 / "summary.md").read_text()
    readme = " ".join((ROOT / "README.md").read_text().split())
    quotes = {
        "by the paper's reward alone {}": "BC on the top 25 % by the paper's reward",
        "IQL, served reward {}": "IQL + Dream2Reward (normalised)",
    }
    short = {
        "success flag {}, served reward": "BC on the top 25 % by success",
        "served reward {}, plain BC": "BC on the top 25 % by Dream2Reward",
        "plain BC {})": "behaviour cloning, all episodes",
        "(success flag {})": "IQL + sparse success flag",
    }
    for text, label in quotes.items():
        assert text.format(_mean_cell(summary, label)) + " " in readme + " ", text
    for text, label in short.items():
        assert text.format(_mean_cell(summary, label).split(" [")[0]) in readme, text


@pytest.fixture(scope="module")
def run_module():
    pytest.importorskip("torchrl")
    sys.path.insert(0, str(EXAMPLE))  # the example imports its sibling iql.py as a script does
    try:
        yield example_module("offline_rl", "run")
    finally:
        sys.path.remove(str(EXAMPLE))


def test_filtered_bc_keeps_the_episodes_with_the_highest_return(run_module):
    from iql import Transitions

    episode = np.array([0, 0, 1, 1, 1, 2, 3, 3])
    reward = np.array([1.0, 1.0, 0.5, 0.5, 0.5, 9.0, -1.0, 0.0])  # returns 2, 1.5, 9, -1
    n = len(episode)
    data = Transitions(
        obs=np.arange(n)[:, None] * 1.0, action=np.zeros((n, 1)), next_obs=np.zeros((n, 1)),
        reward=reward, terminated=np.zeros(n, bool), episode=episode,
    )  # fmt: skip
    top = run_module.top_episodes(data, 0.5)  # 2 of 4 episodes: 2 (return 9) and 0 (2)
    assert sorted(set(top.episode)) == [0, 2] and list(top.obs[:, 0]) == [0, 1, 5]
    assert set(run_module.top_episodes(data, 0.01).episode) == {2}  # at least one
    # the upper bound: episodes 1 and 3 succeeded, so they come first whatever their return
    won = np.array([False, True, False, True])
    assert sorted(set(run_module.top_episodes(data, 0.5, first=won).episode)) == [1, 3]
    assert set(run_module.top_episodes(data, 0.75, first=won).episode) == {1, 2, 3}


def test_the_heads_reward_holds_each_grid_frames_progress_over_its_env_steps():
    heads = example_module("offline_rl", "heads_labels")
    frame_t = np.array([0.0, 0.1, 0.2, 0.3])  # grid frames; the first has no reward yet
    p = np.array([np.nan, 0.2, 0.5, 0.9])
    valid = np.array([False, True, True, True])
    step_t = np.arange(10) * 0.0375  # observation times: 9 env steps, each ends at the next
    reward, ready = heads.heads_step_rewards(p, valid, frame_t, step_t)
    assert list(ready) == [False, False, True, True, True, True, True, True, True]
    assert np.allclose(reward, [0, 0, 0.2, 0.2, 0.2, 0.5, 0.5, 0.9, 0.9])


def test_rewards_are_standardised_per_source(run_module):
    from iql import standardised

    got = standardised(np.array([1.0, 2.0, 3.0]))
    assert np.allclose(got, [-1.224744871, 0.0, 1.224744871])
    assert np.array_equal(standardised(np.ones(4)), np.zeros(4))  # a constant reward: 0


def test_success_rate_counts_the_success_flag_at_any_step(run_module):
    pytest.importorskip("metaworld")
    from metaworld.policies import SawyerReachV3Policy

    expert = SawyerReachV3Policy()
    assert run_module.success_rate(expert.get_action, "reach-v3", 3, 0, 150) == 1.0
    still = run_module.success_rate(lambda obs: np.zeros(4), "reach-v3", 3, 0, 150)
    assert still == 0.0


def test_each_seed_is_evaluated_on_its_own_configurations(run_module):
    """Seed k's policies meet the configurations of MT1(task, S + k): other goals per seed."""
    pytest.importorskip("metaworld")
    import metaworld

    goals = [
        [c.data for c in metaworld.MT1("reach-v3", seed=10 + k).train_tasks[:3]] for k in (0, 1)
    ]
    assert goals[0] != goals[1]
    protocol = {"mt1_seed": 10, "horizon": 30}
    assert [run_module.eval_mt1_seed(protocol, k) for k in (0, 1, 4)] == [10, 11, 14]


def test_heads_labels_replace_the_step_reward_by_p_t_and_refuse_a_missing_label(tmp_path):
    from conftest import moving_square
    from dream2reward.data import DatasetWriter, Episode, uniform_timestamps
    from dream2reward.data.steps import Steps

    heads = example_module("offline_rl", "heads_labels")
    t = uniform_timestamps(4, 10)  # 4 grid frames at 10 fps, 9 env steps between them
    step_t = np.arange(10) * (0.3 / 9)
    steps = Steps(np.zeros((10, 3)), np.zeros((9, 2)), step_t, np.zeros(9, bool), np.zeros(9, bool))
    w = DatasetWriter(tmp_path / "d")
    w.add(Episode("e0", "push", moving_square(4), t, success=True, steps=steps), fps=10.0)
    labels = tmp_path / "labels"
    labels.mkdir()
    (labels / "index.jsonl").write_text('{"id": "e0"}\n')
    p = np.array([np.nan, 0.2, 0.5, 0.9])
    arrays = {"timestamps": t, "progress": p, "valid": np.isfinite(p), "step_reward": np.ones(9)}
    np.savez(labels / "e0.npz", **arrays)
    assert heads.write_heads_labels(tmp_path / "d", labels, tmp_path / "out") == 1
    with np.load(tmp_path / "out" / "e0.npz") as z:
        assert np.allclose(z["step_reward"], [0, 0, 0.2, 0.2, 0.2, 0.5, 0.5, 0.5, 0.9])
        assert np.array_equal(z["progress"], p, equal_nan=True)  # the rest as labelled
    assert (tmp_path / "out" / "index.jsonl").read_text() == '{"id": "e0"}\n'
    (labels / "e0.npz").unlink()
    with pytest.raises(SystemExit, match="no labels for episode 'e0'"):
        heads.write_heads_labels(tmp_path / "d", labels, tmp_path / "out2")
