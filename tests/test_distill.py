"""Distillation (`d2r distill`): a student field that reaches its teacher's endpoint in fewer
Euler steps, trained on successful demonstrations only."""

from __future__ import annotations

import csv

import pytest
import torch
from test_training import make_dataset

from conftest import tiny_config, write_tiny_checkpoint
from dream2reward import RewardModel
from dream2reward.model.checkpoint import load_weights
from dream2reward.training.distill import DistillConfig, distill


def _teacher(tmp_path):
    """A random, curved field (write_tiny_checkpoint), integrated in 5 steps."""
    from safetensors.torch import load_file, save_file

    data = make_dataset(tmp_path / "d", success=True)
    from dream2reward.encoders import EncoderSpec

    # the encoders' specs with every option spelled out, as `d2r train` records them
    vision = EncoderSpec(
        "efficientnet-lite0", options={"image_size": 64, "layer": "stage5", "pool": 1}
    )
    language = EncoderSpec("minilm", options={"pooling": "mean", "max_length": 64})
    cfg = tiny_config(ode_steps=5, vision=vision, language=language)
    ckpt = write_tiny_checkpoint(tmp_path / "t", cfg)
    w = load_file(str(ckpt / "model.safetensors"))  # weights std 0.05 -> 0.4: a curved path
    w = {k: v * 8 if k.startswith("field.") and v.dim() > 1 else v for k, v in w.items()}
    save_file(w, str(ckpt / "model.safetensors"))
    return data, ckpt


def test_the_student_reaches_the_teachers_endpoint_closer_in_one_step(tmp_path):
    data, teacher = _teacher(tmp_path)
    cfg = DistillConfig(
        steps=60,
        batch_size=8,
        lr=3e-3,
        contexts=32,
        val_contexts=16,
        log_every=20,
        runtime="onnxruntime",
    )
    model = distill(teacher, [data], tmp_path / "s", cfg, progress=False)
    rows = list(csv.DictReader((tmp_path / "s" / "metrics.csv").open()))
    first, last = float(rows[0]["val_error"]), float(rows[-1]["val_error"])
    assert last < 0.5 * first  # the teacher's own first step is the starting point
    s, t = load_weights(model), load_weights(teacher)
    assert s.config.ode_steps == 1 and t.config.ode_steps == 5
    # everything but the field's weights, the step count and the encoder's runtime is the
    # teacher's
    assert s.config.vision.options["runtime"] == "onnxruntime"
    assert s.config.replace(ode_steps=5, vision=t.config.vision) == t.config
    assert torch.equal(s.noise, t.noise) and torch.equal(s.normalizer.mean, t.normalizer.mean)
    assert s.meta["distilled"]["teacher_steps"] == 5
    m = RewardModel.load(model)  # loads and serves as a checkpoint
    assert m.engine.config.ode_steps == 1


def test_distill_refuses_a_student_as_slow_as_its_teacher(tmp_path):
    import pytest

    data, teacher = _teacher(tmp_path)
    with pytest.raises(ValueError, match="fewer than the teacher"):
        distill(teacher, [data], tmp_path / "s", DistillConfig(student_steps=5), progress=False)


def test_distill_refuses_failures(tmp_path, capsys):
    from dream2reward.cli.main import main

    _, teacher = _teacher(tmp_path)
    bad = make_dataset(tmp_path / "f", success=False)
    assert (
        main(["distill", "--model", str(teacher), "--data", str(bad), "--out", str(tmp_path / "s")])
        == 2
    )
    assert "successful demonstrations only" in capsys.readouterr().err
    slow = ["distill", "--model", str(teacher), "--data", str(bad), "--out", str(tmp_path / "t")]
    assert main([*slow, "--student-steps", "5"]) == 2  # one line naming the range, no traceback
    assert "student_steps must be in 1..4" in capsys.readouterr().err


def test_adapting_a_distilled_model_integrates_the_fine_tuned_flow_with_the_teachers_steps(
    tmp_path,
):
    """`d2r adapt` trains a flow again (flow matching at every τ): a one-step student's
    fine-tune is served with its teacher's Euler steps, not the student's one."""
    from dream2reward.cli.main import main

    data, teacher = _teacher(tmp_path)
    cfg = DistillConfig(steps=2, batch_size=4, contexts=8, val_contexts=4, log_every=1)
    student = distill(teacher, [data], tmp_path / "s", cfg, progress=False)
    run = ["adapt", "--model", str(student), "--data", str(data), "--steps", "2"]
    assert main([*run, "--out", str(tmp_path / "a"), "--heads", "drop"]) == 0
    assert load_weights(tmp_path / "a" / "model").config.ode_steps == 5


def test_only_the_embedded_encoders_take_a_runtime():
    from dream2reward.encoders import EncoderSpec
    from dream2reward.foundations.errors import InputError
    from dream2reward.training.distill import served_runtime

    lite = EncoderSpec("efficientnet-lite0", options={"image_size": 64})
    assert served_runtime(lite, None) is None and served_runtime(lite, "torch") is None
    assert served_runtime(lite, "onnxruntime") == "onnxruntime"
    with pytest.raises(InputError, match="has no runtime"):
        served_runtime(EncoderSpec("hf-vision", path="/models/dinov2"), "onnxruntime")
