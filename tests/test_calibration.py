"""A checkpoint's calibration holds only for the raw reward it was estimated on: `d2r calibrate`
records what that reward was made of (model.reward_identity: the weights, the progress head,
the config), and a checkpoint changed since drops it at load (normalized NaN, GetModelInfo
calibrated false), with a warning naming what changed and what to run. A calibration of the
first format (no record) is taken as it is."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest

from conftest import (
    add_progress_head,
    moving_square,
    running_server,
    scrape,
    write_tiny_checkpoint,
)
from dream2reward import RewardModel
from dream2reward.cli.main import main
from dream2reward.data import DatasetWriter, uniform_timestamps
from dream2reward.data import Episode as Demo
from dream2reward.foundations.errors import CheckpointError
from dream2reward.model.calibration import Calibration
from dream2reward.model.checkpoint import read_config
from dream2reward.model.reward_identity import measured, stale
from dream2reward_client import Episode, RewardClient

TASK = "push"


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A tiny checkpoint calibrated by `d2r calibrate` on three episodes."""
    root = tmp_path_factory.mktemp("cal")
    ckpt = write_tiny_checkpoint(root / "m")
    w = DatasetWriter(root / "d")
    for i in range(3):
        frames = moving_square(10, seed=i)
        w.add(Demo(f"e{i}", TASK, frames, uniform_timestamps(10, 10)), fps=10.0)
    assert main(["calibrate", "--model", str(ckpt), "--data", str(root / "d")]) == 0
    return ckpt


def why(ckpt) -> str | None:
    return stale(ckpt, Calibration.load(ckpt / "calibration.json"), read_config(ckpt)[0])


def normalized(ckpt) -> np.ndarray:
    s = RewardModel.load(ckpt).score_episode(moving_square(10, seed=0), TASK)
    return s.normalized[s.valid]


def edit_config(ckpt, change) -> None:
    doc = json.loads((ckpt / "config.json").read_text())
    change(doc["config"])
    (ckpt / "config.json").write_text(json.dumps(doc))


def test_calibrate_records_what_the_reward_it_measured_was_made_of(calibrated):
    doc = json.loads((calibrated / "calibration.json").read_text())
    assert doc["format"] == 2 and doc["measured"] == measured(calibrated)
    assert doc["measured"]["progress"] is None and set(doc["stats"]) == {TASK, "*"}
    assert why(calibrated) is None and np.isfinite(normalized(calibrated)).all()


def test_what_does_not_decide_the_reward_changes_nothing(calibrated, tmp_path):
    ckpt = shutil.copytree(calibrated, tmp_path / "m")
    doc = json.loads((ckpt / "config.json").read_text())
    doc["meta"]["name"] = "renamed"  # the name, and where a plug-in encoder was read from
    doc["config"]["vision"]["path"] = str(tmp_path / "elsewhere")
    (ckpt / "config.json").write_text(json.dumps(doc))
    assert why(ckpt) is None
    # a setting an older release did not record is read with its default: not a change
    cal = json.loads((ckpt / "calibration.json").read_text())
    del cal["measured"]["config"]["reward"]["eps_rest"]
    (ckpt / "calibration.json").write_text(json.dumps(cal))
    assert why(ckpt) is None


@pytest.mark.parametrize("change", ["progress head", "weights", "setting", "fps"])
def test_a_changed_reward_drops_the_calibration_at_load(calibrated, tmp_path, caplog, change):
    ckpt = shutil.copytree(calibrated, tmp_path / "m")
    if change == "progress head":  # e.g. a `d2r mix-heads` head copied in
        add_progress_head(ckpt, weight=0.5)
        named = "its progress head and config.json's progress_weight"
    elif change == "weights":
        write_tiny_checkpoint(tmp_path / "other", seed=1)
        shutil.copy(tmp_path / "other" / "model.safetensors", ckpt / "model.safetensors")
        named = "its weights"
    elif change == "setting":  # an inference setting written into config.json by hand
        edit_config(ckpt, lambda c: c["reward"].update(eps_num=0.5))
        named = "config.json's reward.eps_num"
    else:  # not an inference setting, and it still changes the reward
        edit_config(ckpt, lambda c: c.update(fps=c["fps"] * 2))
        named = "config.json's fps"
    text = why(ckpt)
    assert text and f"({named} changed since `d2r calibrate`)" in text and "d2r calibrate" in text
    with caplog.at_level(logging.WARNING):
        assert np.isnan(normalized(ckpt)).all()
    assert named in caplog.text
    # recalibrating makes it hold again
    assert main(["calibrate", "--model", str(ckpt), "--data", str(calibrated.parent / "d")]) == 0
    assert why(ckpt) is None and np.isfinite(normalized(ckpt)).all()


def test_calibrate_with_new_settings_records_them(calibrated, tmp_path, caplog):
    ckpt = shutil.copytree(calibrated, tmp_path / "m")
    data = ["--data", str(calibrated.parent / "d")]
    with caplog.at_level(logging.WARNING):
        assert main(["calibrate", "--model", str(ckpt), *data, "--ode-steps", "3"]) == 0
    assert "estimated on another raw reward" not in caplog.text  # no warning to itself
    assert read_config(ckpt)[0].ode_steps == 3 and why(ckpt) is None


def test_the_server_reports_a_stale_checkpoint_uncalibrated(calibrated, tmp_path):
    ckpt = shutil.copytree(calibrated, tmp_path / "m")
    with running_server(RewardModel.load(ckpt)) as srv, RewardClient(f"localhost:{srv.port}") as c:
        assert c.info().calibrated
    edit_config(ckpt, lambda c: c["reward"].update(tau_m=0.5))
    doc = json.loads((ckpt / "config.json").read_text())
    doc["meta"]["tasks"] = [TASK]  # as `d2r train` records them
    (ckpt / "config.json").write_text(json.dumps(doc))
    with running_server(RewardModel.load(ckpt)) as srv, RewardClient(f"localhost:{srv.port}") as c:
        assert not c.info().calibrated
        with c.stream(Episode(task=TASK)) as s:
            [s.score(f) for f in moving_square(6)]
        metrics = scrape(srv.metrics_port)
    # a trained task keeps its own text as its metric label without its calibration
    assert ("d2r_raw_reward_count", frozenset({("task", TASK)})) in metrics


def test_a_calibration_without_a_record_is_taken_as_it_is(calibrated, tmp_path):
    ckpt = shutil.copytree(calibrated, tmp_path / "m")
    stats = json.loads((ckpt / "calibration.json").read_text())["stats"]
    (ckpt / "calibration.json").write_text(json.dumps(stats))  # the first format
    add_progress_head(ckpt, weight=0.5)  # cannot be told apart: held
    assert Calibration.load(ckpt / "calibration.json").measured is None
    assert why(ckpt) is None and np.isfinite(normalized(ckpt)).all()


def test_calibration_files_are_read_by_their_format(tmp_path):
    f = tmp_path / "calibration.json"
    f.write_text(json.dumps({"format": {"mu": 0.5, "sigma": 2.0}}))  # a first-format task
    assert Calibration.load(f).stats == {"format": (0.5, 2.0)}
    f.write_text(json.dumps({"format": 3, "measured": {}, "stats": {}}))
    with pytest.raises(CheckpointError, match=r"calibration format 3 is newer.*upgrade"):
        Calibration.load(f)
    bads = (
        '{"format": 2}',
        "{not json",
        '{"*": {"mu": 1}}',
        '{"format": 2, "measured": 3, "stats": {}}',
    )
    for bad in bads:
        f.write_text(bad)
        with pytest.raises(CheckpointError, match=r"unreadable calibration.*d2r calibrate"):
            Calibration.load(f)


def test_the_default_model_records_what_its_calibration_measured():
    """So a copy of it given another progress/ (the MODEL_CARD's candidate recipe) is stale."""
    from dream2reward.model.reward_model import default_model_path

    path = default_model_path()
    assert Calibration.load(path / "calibration.json").measured is not None
    assert why(path) is None


def test_a_task_without_its_own_calibration_is_flagged_and_warned(calibrated):
    """`normalized` for a task the model was not calibrated on uses the pooled statistics: the
    stream says so (SessionStarted.normalized_pooled -> ScoreStream.normalized_pooled) and warns
    once; a calibrated task, or a stream not asking for normalized, is not flagged."""
    import warnings

    from dream2reward_client import PooledNormalizationWarning

    with (
        running_server(RewardModel.load(calibrated)) as srv,
        RewardClient(f"localhost:{srv.port}") as c,
    ):
        ep = Episode(task="a task never calibrated", normalized=True)
        with pytest.warns(PooledNormalizationWarning, match="pooled"), c.stream(ep) as s:
            out = [s.score(f) for f in moving_square(10)]
        assert s.normalized_pooled and any(r.ready for r in out)
        assert all(np.isfinite(r.normalized) for r in out if r.ready)
        with warnings.catch_warnings():
            warnings.simplefilter("error", PooledNormalizationWarning)
            for ep in (Episode(task=TASK, normalized=True), Episode(task="other")):
                with c.stream(ep) as s:
                    s.score(moving_square(1)[0])
                assert not s.normalized_pooled
