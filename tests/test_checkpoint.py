"""Checkpoint format: safetensors + JSON, round trip, clear errors."""

from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file

from conftest import moving_square, write_tiny_checkpoint
from dream2reward import RewardModel
from dream2reward.foundations.errors import CheckpointError
from dream2reward.model.checkpoint import frozen_noise, load_weights


def test_layout_and_round_trip(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "m")
    doc = json.loads((ckpt / "config.json").read_text())
    cfg = doc["config"]
    for key in (
        "vision",
        "language",
        "latent_shape",
        "history",
        "horizon",
        "offsets",
        "fps",
        "ode_steps",
        "noise_seed",
        "format_version",
    ):
        assert key in cfg
    assert cfg["history"] == 4 and cfg["horizon"] == 2 and cfg["offsets"] == [1, 2, 4, 8, 16]
    assert cfg["ode_steps"] == 10
    tensors = load_file(str(ckpt / "model.safetensors"))
    assert {"noise.x0", "normalizer.mean", "normalizer.std"} <= set(tensors)
    w = load_weights(ckpt)
    assert torch.equal(w.noise, frozen_noise(w.config))  # seeded and stored
    a = RewardModel.load(ckpt).score_episode(moving_square(8), "t").raw
    b = RewardModel.load(ckpt).score_episode(moving_square(8), "t").raw
    assert (a[2:] == b[2:]).all()


def test_missing_and_corrupt_checkpoints(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        RewardModel.load(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(CheckpointError, match=r"expected config\.json"):
        RewardModel.load(tmp_path / "empty")
    ckpt = write_tiny_checkpoint(tmp_path / "m")
    (ckpt / "model.safetensors").write_bytes(b"not a safetensors file")
    with pytest.raises(CheckpointError, match="unreadable"):
        RewardModel.load(ckpt)


def test_newer_format_is_refused(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "m")
    doc = json.loads((ckpt / "config.json").read_text())
    doc["config"]["format_version"] = 99
    (ckpt / "config.json").write_text(json.dumps(doc))
    with pytest.raises(CheckpointError, match="upgrade"):
        RewardModel.load(ckpt)


def test_model_version_changes_with_what_is_served(tmp_path):
    """GetModelInfo's model_version hashes weights, settings and calibration: a copy set to
    other Euler steps or recalibrated is another version; an identical copy is the same."""
    import shutil

    from dream2reward.model.checkpoint import update_config
    from dream2reward.serving.model_info import model_info
    from dream2reward.serving.settings import ServerSettings

    def version(path):
        return model_info(RewardModel.load(path), ServerSettings(), "t").model_version.split("@")[1]

    a = write_tiny_checkpoint(tmp_path / "a")
    b = tmp_path / "b"
    shutil.copytree(a, b)
    assert version(a) == version(b)
    update_config(b, ode_steps=5)
    stepped = version(b)
    assert stepped != version(a)
    (b / "calibration.json").write_text(json.dumps({"*": {"mu": 0.1, "sigma": 0.2}}))
    assert version(b) not in (stepped, version(a))
