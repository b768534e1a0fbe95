"""A checkpoint's progress head: raw = r_t + w·p_t (model.reward.with_progress), the same
offline and streamed, bitwise; p_t as a component; w an inference setting; typed refusals."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from conftest import (
    add_progress_head,
    moving_square,
    running_server,
    same,
    tiny_config,
    write_tiny_checkpoint,
)
from dream2reward import RewardModel
from dream2reward.foundations.errors import CheckpointError, InputError
from dream2reward.model.checkpoint import digest
from dream2reward.model.reward import with_progress
from dream2reward_client import Episode, RewardClient

FRAMES = moving_square(16)
TASK = "push the square"


@pytest.fixture(scope="module")
def headed(tmp_path_factory):
    return add_progress_head(write_tiny_checkpoint(tmp_path_factory.mktemp("h") / "m"), 0.5)


def test_raw_adds_w_times_progress_and_w_0_is_the_paper_reward(headed, tmp_path):
    s = RewardModel.load(headed).score_episode(FRAMES, TASK)
    paper = RewardModel.load(headed, inference={"progress_weight": 0}).score_episode(FRAMES, TASK)
    plain = RewardModel.load(write_tiny_checkpoint(tmp_path / "plain")).score_episode(FRAMES, TASK)
    v = s.valid
    assert v.sum() == len(FRAMES) - 2 and np.array_equal(v, paper.valid)
    p = s.progress[v]
    assert np.all((p >= 0) & (p <= 1)) and np.ptp(p) > 0  # a sigmoid, moving with the frames
    assert same(s.progress, paper.progress)  # the component is reported at any weight
    assert same(s.raw[v], with_progress(paper.raw[v], p, 0.5))  # the equation, bitwise
    assert same(paper.raw, plain.raw) and same(paper.angular, s.angular)  # w = 0: the paper's
    assert np.isnan(plain.progress).all()  # no head: no component


def test_streamed_equals_offline_with_a_progress_head(headed):
    model = RewardModel.load(headed)
    offline = model.score_episode(FRAMES, TASK)
    with running_server(model) as srv, RewardClient(f"localhost:{srv.port}") as c:
        info = c.info()
        assert info.progress_weight == 0.5 and info.has_progress_head
        with c.stream(Episode(task=TASK)) as s:
            streamed = list(s.score_many(FRAMES))
        episode = c.score_episode(FRAMES, TASK)
    for results in (streamed, episode.results):
        assert [r.ready for r in results] == list(offline.valid)
        assert same([r.raw for r in results], offline.raw)
        assert same([r.progress for r in results], offline.progress)
        assert same([r.angular for r in results], offline.angular)


def test_batching_does_not_change_progress(headed):
    """Episodes scored together or one by one (other readout batches): the same bits."""
    model = RewardModel.load(headed)
    from dream2reward.model.reward_model import EpisodeInput

    eps = [EpisodeInput(moving_square(12, seed=i), TASK) for i in range(3)]
    together = model.score_episodes(eps)
    for e, t in zip(eps, together, strict=True):
        alone = model.score_episodes([e], batch_size=1)[0]
        assert same(alone.progress, t.progress) and same(alone.raw, t.raw)


def test_progress_weight_is_an_inference_setting_with_limits(headed, tiny_ckpt):
    m = RewardModel.load(headed, inference={"progress_weight": "2"})
    assert m.config.progress_weight == 2.0 and m.inference_settings()["progress_weight"] == 2.0
    with pytest.raises(InputError, match="needs a progress head"):
        RewardModel.load(tiny_ckpt, inference={"progress_weight": 0.5})
    for bad in ("-1", "11", "nan"):
        with pytest.raises(InputError, match="progress_weight"):
            RewardModel.load(headed, inference={"progress_weight": bad})


def test_a_head_is_part_of_the_checkpoints_identity_and_is_checked(headed, tiny_ckpt, tmp_path):
    assert digest(headed) != digest(write_tiny_checkpoint(tmp_path / "plain"))
    assert digest(tmp_path / "plain") == digest(tiny_ckpt)  # no head: the digest as before
    other = shutil.copytree(headed, tmp_path / "other")
    meta = json.loads((other / "progress" / "baseline.json").read_text())
    (other / "progress" / "baseline.json").write_text(json.dumps({**meta, "fps": 26.0}))
    assert digest(other) != digest(headed)
    with pytest.raises(CheckpointError, match="on the model's encoders and grid"):
        RewardModel.load(other)
    (other / "progress" / "weights.safetensors").write_bytes(b"not safetensors")
    with pytest.raises(CheckpointError, match="unreadable progress head"):
        RewardModel.load(other)
    nolang = add_progress_head(
        write_tiny_checkpoint(tmp_path / "nolang", tiny_config(use_language=False)), 0.5
    )
    with pytest.raises(CheckpointError, match="without language cannot carry a progress head"):
        RewardModel.load(nolang)
    for bad, why in (
        ({"history": 7}, "history must be 1..6"),  # beyond what a resumed session replays
        ({"history": "four"}, "history must be"),
        ({"vision": "x"}, "lacks its encoders"),
    ):
        broken = add_progress_head(write_tiny_checkpoint(tmp_path / "b"), 0.5, **bad)
        with pytest.raises(CheckpointError, match=why):
            RewardModel.load(broken)
    long_head = add_progress_head(write_tiny_checkpoint(tmp_path / "long"), 0.5, reads=6)
    assert RewardModel.load(long_head).engine.progress_history == 6  # span 6 at horizon 2
    with pytest.raises(InputError, match="choose a horizon of at least 2"):
        RewardModel.load(long_head, inference={"horizon": 1})  # span 5: the head reads 6
    shutil.rmtree(other / "progress")  # config.json still asks for w = 0.5
    with pytest.raises(CheckpointError, match=r'has no progress/ head.*"progress_weight": 0'):
        RewardModel.load(other)


def test_eval_refuses_a_second_progress_term(headed, tmp_path):
    """`d2r eval --progress-weight` on a model that has its own head would count progress
    twice; it says how to combine the baseline with the alignment reward alone."""
    from dream2reward.data import DatasetWriter, Episode, uniform_timestamps
    from dream2reward.evaluation.runner import evaluate

    w = DatasetWriter(tmp_path / "d")
    for i, ok in enumerate((True, False)):
        clip = moving_square(6, seed=i)
        w.add(Episode(f"e{i}", TASK, clip, uniform_timestamps(6, 10.0), success=ok), fps=10.0)
    with pytest.raises(InputError, match="--set progress_weight=0"):
        evaluate(headed, tmp_path / "d", tmp_path / "r", progress_weight=0.5)


def test_the_head_runs_at_the_engines_thread_count(headed):
    """The engine pins torch's intra-op threads for every network, the head's too, so the
    caller's thread count does not reach the rewards."""
    import torch

    model = RewardModel.load(headed, threads=1)
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = model.score_episode(FRAMES, TASK)
        torch.set_num_threads(2)
        two = model.score_episode(FRAMES, TASK)
    finally:
        torch.set_num_threads(before)
    assert same(one.progress, two.progress) and same(one.raw, two.raw)


def test_a_calibration_holds_only_under_the_settings_it_was_made_under(headed, tmp_path):
    """`d2r calibrate` estimates (μ, σ) under the checkpoint's own settings; loaded with other
    weights w (or any inference override that changes raw), the model is uncalibrated."""
    from dream2reward.cli.main import main
    from dream2reward.data import DatasetWriter, Episode, uniform_timestamps

    ckpt = shutil.copytree(headed, tmp_path / "m")
    w = DatasetWriter(tmp_path / "d")
    for i in range(2):
        w.add(
            Episode(f"e{i}", TASK, moving_square(10, seed=i), uniform_timestamps(10, 10)), fps=10.0
        )
    assert main(["calibrate", "--model", str(ckpt), "--data", str(tmp_path / "d")]) == 0
    same_w = RewardModel.load(ckpt, inference={"progress_weight": "0.5"})  # the saved value
    assert np.isfinite(same_w.score_episode(FRAMES, TASK).normalized[2:]).all()
    for change in ({"progress_weight": 0}, {"ode_steps": 3}):
        other = RewardModel.load(ckpt, inference=change)
        s = other.score_episode(FRAMES, TASK)
        assert np.isnan(s.normalized).all() and np.isfinite(s.raw[s.valid]).all()
        assert not other.engine.calibration.stats  # GetModelInfo: calibrated false
