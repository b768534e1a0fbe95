"""`d2r mix-heads`: a checkpoint's progress head made of several, p = Σ v_i p_i with v_i =
w_i / Σ w (model.progress_head, baselines.mixture); served at progress_weight Σ w the reward is
r + Σ w_i p_i, the same offline and streamed, bitwise; typed refusals."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import add_progress_head, moving_square, running_server, same, write_tiny_checkpoint
from dream2reward import RewardModel
from dream2reward.baselines import load_scorer
from dream2reward.cli.main import main
from dream2reward.foundations.errors import CheckpointError
from dream2reward.model.reward import with_progress
from dream2reward_client import Episode, RewardClient

FRAMES = moving_square(16)
TASK = "push the square"


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    """Two heads on the tiny checkpoint's encoders (4 and 2 latents read), and a model whose
    progress/ is their mixture at weights 1 and 0.25, served at progress_weight 1.25."""
    root = tmp_path_factory.mktemp("mix")
    a = add_progress_head(write_tiny_checkpoint(root / "a"), 1.0, seed=0, reads=4)
    b = add_progress_head(write_tiny_checkpoint(root / "b"), 1.0, seed=1, reads=2)
    mixed = add_progress_head(write_tiny_checkpoint(root / "m"), 1.25)
    shutil.rmtree(mixed / "progress")
    head = ["--head", f"{a / 'progress'}=1", "--head", f"{b / 'progress'}=0.25"]
    assert main(["mix-heads", *head, "--out", str(mixed / "progress")]) == 0
    return a, b, mixed


def test_the_mixture_is_the_weighted_sum_of_its_members(parts, capsys):
    a, b, mixed = parts
    pa, pb = (RewardModel.load(m).score_episode(FRAMES, TASK) for m in (a, b))
    s = RewardModel.load(mixed).score_episode(FRAMES, TASK)
    v = s.valid  # the horizon decides which steps are scored, not the heads
    assert np.array_equal(v, pa.valid) and np.array_equal(v, pb.valid) and v.sum() > 8
    expect = (pa.progress[v] + 0.25 * pb.progress[v]) / 1.25
    assert np.allclose(s.progress[v], expect, atol=1e-6) and np.ptp(s.progress[v]) > 0
    assert np.all((s.progress[v] >= 0) & (s.progress[v] <= 1))
    paper = RewardModel.load(mixed, inference={"progress_weight": 0}).score_episode(FRAMES, TASK)
    assert same(s.raw[v], with_progress(paper.raw[v], s.progress[v], 1.25))  # r + 1.25 p
    meta = json.loads((mixed / "progress" / "baseline.json").read_text())
    assert [m["weight"] for m in meta["members"]] == [0.8, 0.2] and meta["history"] == 4
    assert meta["progress_weight"] == 1.25  # what the mixture is meant to be served at


def test_a_hand_edited_mixture_is_refused_at_load(parts, tmp_path):
    bad = shutil.copytree(parts[2], tmp_path / "bad")
    path = bad / "progress" / "baseline.json"
    meta = json.loads(path.read_text())
    for change, message in (
        ({"weight": 0.9}, "weights must sum to 1"),
        ({"weight": float("nan")}, "weight must be in"),
        ({"history": 99}, "history must be 1.."),
    ):
        edited = {**meta, "members": [{**meta["members"][0], **change}, meta["members"][1]]}
        path.write_text(json.dumps(edited))
        with pytest.raises(CheckpointError, match=message):
            RewardModel.load(bad)


def test_streamed_equals_offline_with_a_mixture(parts):
    model = RewardModel.load(parts[2])
    offline = model.score_episode(FRAMES, TASK)
    with running_server(model) as srv, RewardClient(f"localhost:{srv.port}") as c:
        assert c.info().has_progress_head and c.info().progress_weight == 1.25
        with c.stream(Episode(task=TASK)) as st:
            streamed = list(st.score_many(FRAMES))
    assert [r.ready for r in streamed] == list(offline.valid)
    assert same([r.raw for r in streamed], offline.raw)
    assert same([r.progress for r in streamed], offline.progress)


def test_mix_heads_refuses_what_it_cannot_mix(parts, tmp_path, capsys):
    a, b, mixed = parts
    ha, hb = str(a / "progress"), str(b / "progress")
    out = ["--out", str(tmp_path / "x")]
    cases = {
        "mix 2..8 progress heads": ["--head", f"{ha}=1"],
        "weight 0.0 is out of range": ["--head", f"{ha}=1", "--head", f"{hb}=0"],
        "weight nan is out of range": ["--head", f"{ha}=nan", "--head", f"{hb}=1"],
        "give DIR=W": ["--head", f"{ha}=1", "--head", hb],
        "sum to 12": ["--head", f"{ha}=6", "--head", f"{hb}=6"],
        "not a single progress head": ["--head", f"{ha}=1", "--head", f"{mixed / 'progress'}=1"],
        "unreadable progress head": ["--head", f"{ha}=1", "--head", f"{tmp_path}=1"],
        "a head is given twice": ["--head", f"{ha}=1", "--head", f"{ha}=0.5"],
    }
    for message, heads in cases.items():
        assert main(["mix-heads", *heads, *out]) == 2, message
        assert message in capsys.readouterr().err
    for taken in (mixed / "progress", a / "progress"):  # a head already there; an input
        assert (
            main(["mix-heads", "--head", f"{ha}=1", "--head", f"{hb}=1", "--out", str(taken)]) == 2
        )
        assert "is not empty (or is one of the heads)" in capsys.readouterr().err
    other = add_progress_head(write_tiny_checkpoint(tmp_path / "o"), 1.0, fps=5.0)
    assert main(["mix-heads", "--head", f"{ha}=1", "--head", f"{other / 'progress'}=1", *out]) == 2
    assert "its fps differ" in capsys.readouterr().err
    with pytest.raises(CheckpointError, match="served as a model checkpoint's progress/"):
        load_scorer(mixed / "progress")
