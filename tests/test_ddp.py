"""Two-process DDP training on CPU (gloo) through torchrun."""

from __future__ import annotations

import os
import subprocess
import sys

import torch
from safetensors.torch import load_file

from conftest import moving_square
from dream2reward import RewardModel
from dream2reward.data import DatasetWriter, Episode, uniform_timestamps


def test_torchrun_two_processes_gloo(tmp_path):
    w = DatasetWriter(tmp_path / "d")
    for i in range(4):
        w.add(
            Episode(f"ep{i}", "push", moving_square(12, seed=i), uniform_timestamps(12, 10)),
            fps=10.0,
        )
    run = tmp_path / "run"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--nproc-per-node",
        "2",
        "--master-port",
        "29517",
        "-m",
        "dream2reward.cli.main",
        "train",
        "--data",
        str(tmp_path / "d"),
        "--out",
        str(run),
        "--steps",
        "4",
        "--batch-size",
        "8",
        "--warmup-steps",
        "1",
        "--ckpt-every",
        "2",
        "--val-every",
        "2",
        "--width",
        "16",
        "--depth",
        "1",
        "--vision-option",
        "image_size=64",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=600)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-4000:]
    state = load_file(str(run / "state" / "state.safetensors"))
    assert "rng.0" in state and "rng.1" in state  # one sampler stream per process
    assert not torch.equal(state["rng.0"], state["rng.1"])
    model = RewardModel.load(run / "model")
    assert model.meta["step"] == 4
    assert model.score_episode(moving_square(8), "push").valid[2:].all()
