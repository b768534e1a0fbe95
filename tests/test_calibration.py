"""A checkpoint's calibration holds only for the raw reward it was estimated on: `d2r calibrate`
records that reward's fingerprint, and a checkpoint whose weights, progress head or saved
inference settings changed since drops it at load (normalized NaN), with a warning saying
what to run. A calibration of the first format (no fingerprint) is taken as it is."""

from __future__ import annotations

import json
import logging
import shutil

import numpy as np
import pytest

from conftest import add_progress_head, moving_square, write_tiny_checkpoint
from dream2reward import RewardModel
from dream2reward.cli.main import main
from dream2reward.data import DatasetWriter, Episode, uniform_timestamps
from dream2reward.model.calibration import Calibration
from dream2reward.model.checkpoint import reward_fingerprint, stale_calibration

TASK = "push"


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    """A tiny checkpoint calibrated by `d2r calibrate` on three episodes."""
    root = tmp_path_factory.mktemp("cal")
    ckpt = write_tiny_checkpoint(root / "m")
    w = DatasetWriter(root / "d")
    for i in range(3):
        frames = moving_square(10, seed=i)
        w.add(Episode(f"e{i}", TASK, frames, uniform_timestamps(10, 10)), fps=10.0)
    assert main(["calibrate", "--model", str(ckpt), "--data", str(root / "d")]) == 0
    return ckpt


def normalized(ckpt) -> np.ndarray:
    s = RewardModel.load(ckpt).score_episode(moving_square(10, seed=0), TASK)
    return s.normalized[s.valid]


def test_calibrate_records_the_fingerprint_of_the_reward_it_measured(calibrated):
    doc = json.loads((calibrated / "calibration.json").read_text())
    assert doc["format"] == 2 and doc["model"] == reward_fingerprint(calibrated)
    assert set(doc["stats"]) == {TASK, "*"}
    assert Calibration.load(calibrated / "calibration.json").model == doc["model"]
    assert stale_calibration(calibrated) is None
    assert np.isfinite(normalized(calibrated)).all()


def test_the_fingerprint_is_the_raw_reward_not_the_name_or_the_calibration(calibrated, tmp_path):
    copy = shutil.copytree(calibrated, tmp_path / "copy")
    doc = json.loads((copy / "config.json").read_text())
    doc["meta"]["name"] = "renamed"
    (copy / "config.json").write_text(json.dumps(doc))
    (copy / "calibration.json").unlink()
    assert reward_fingerprint(copy) == reward_fingerprint(calibrated)


@pytest.mark.parametrize("change", ["progress head", "weights", "setting"])
def test_a_changed_reward_drops_the_calibration_at_load(calibrated, tmp_path, caplog, change):
    ckpt = shutil.copytree(calibrated, tmp_path / "m")
    if change == "progress head":  # e.g. a `d2r mix-heads` head copied in
        add_progress_head(ckpt, weight=0.5)
    elif change == "weights":
        write_tiny_checkpoint(tmp_path / "other", seed=1)
        shutil.copy(tmp_path / "other" / "model.safetensors", ckpt / "model.safetensors")
    else:  # an inference setting written into config.json by hand
        doc = json.loads((ckpt / "config.json").read_text())
        doc["config"]["reward"]["eps_num"] = 0.5
        (ckpt / "config.json").write_text(json.dumps(doc))
    why = stale_calibration(ckpt)
    assert why and "d2r calibrate" in why and reward_fingerprint(ckpt) in why
    with caplog.at_level(logging.WARNING):
        assert np.isnan(normalized(ckpt)).all()
    assert "estimated on another raw reward" in caplog.text
    # recalibrating makes it hold again
    assert main(["calibrate", "--model", str(ckpt), "--data", str(calibrated.parent / "d")]) == 0
    assert stale_calibration(ckpt) is None and np.isfinite(normalized(ckpt)).all()


def test_a_calibration_without_a_fingerprint_is_taken_as_it_is(calibrated, tmp_path):
    ckpt = shutil.copytree(calibrated, tmp_path / "m")
    stats = json.loads((ckpt / "calibration.json").read_text())["stats"]
    (ckpt / "calibration.json").write_text(json.dumps(stats))  # the first format
    add_progress_head(ckpt, weight=0.5)  # cannot be told apart: held
    assert Calibration.load(ckpt / "calibration.json").model is None
    assert stale_calibration(ckpt) is None
    assert np.isfinite(normalized(ckpt)).all()
