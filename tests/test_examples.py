"""The RL examples run end to end at tiny sizes (their real runs are README commands):
Meta-World rollouts -> d2r label --minari (Dream2Reward and the progress baseline) -> IQL and
BC from TorchRL -> held-out evaluation, and SAC through RewardVecEnv against `d2r serve`."""

from __future__ import annotations

import ctypes.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import d2r_serve, free_port
from dream2reward.cli.main import main

ROOT = Path(__file__).resolve().parents[1]
pytestmark = [
    pytest.mark.sim,
    pytest.mark.skipif(
        ctypes.util.find_library("OSMesa") is None,
        reason="needs OSMesa: apt-get install -y libosmesa6",
    ),
]


def _env(tmp_path) -> dict:
    env = dict(os.environ, MINARI_DATASETS_PATH=str(tmp_path / "minari"), HF_HUB_OFFLINE="1")
    return env | {"MUJOCO_GL": "osmesa", "PYOPENGL_PLATFORM": "osmesa"}


def test_offline_rl_example_runs(tmp_path, monkeypatch):
    pytest.importorskip("torchrl")
    env = _env(tmp_path)
    monkeypatch.setenv("MINARI_DATASETS_PATH", env["MINARI_DATASETS_PATH"])
    data = str(tmp_path / "data")
    gen = ["data", "metaworld", "--tasks", "drawer-open-v3", "--seeds-per-task", "1"]
    gen += ["--seed-start", "9000", "--modes", "expert,random", "--protocols", "fixed"]
    assert main([*gen, "--episode-steps", "30", "--cameras", "3:64", "--out", data]) == 0
    label = ["label", "--data", data]
    assert main([*label, "--out", str(tmp_path / "l"), "--minari", "mw/{task}/d2r-v0"]) == 0
    progress = str(ROOT / "examples/offline_rl/progress-v2")
    label += ["--model", progress, "--step-reward", "raw", "--out", str(tmp_path / "p")]
    assert main([*label, "--minari", "mw/{task}/progress-v0"]) == 0
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "examples/offline_rl/run.py"), "--minari", "mw"]
    cmd += ["--tasks", "drawer-open-v3", "--seeds", "1", "--steps", "4", "--every", "2"]
    cmd += ["--curve-episodes", "1", "--eval-episodes", "1", "--workers", "1", "--out", str(out)]
    subprocess.run(cmd, env=env, check=True, timeout=300, capture_output=True)
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines()]
    assert {(r["method"], r["step"]) for r in rows} == {
        (m, s)
        for m in ("d2r", "progress", "sparse", "bc", "d2r-top", "progress-top", "sparse-top")
        for s in (2, 4)
    }
    assert json.loads((out / "data.json").read_text())["drawer-open-v3"]["episodes"] == 2
    assert "behaviour cloning" in (out / "summary.md").read_text()
    assert (out / "curves.png").stat().st_size > 10_000


def test_online_sac_example_runs_against_a_real_server(tmp_path):
    port, model = free_port(), ROOT / "server/dream2reward/assets/default_model"
    server = d2r_serve(model, port, tmp_path / "serve.log", "--metrics-port", str(free_port()))
    out = tmp_path / "out"
    cmd = [sys.executable, str(ROOT / "examples/online_sac/run.py")]
    cmd += ["--target", f"localhost:{port}", "--steps", "48", "--learning-starts", "16"]
    cmd += ["--horizon", "12", "--size", "128", "--out", str(out)]
    try:
        subprocess.run(cmd, env=_env(tmp_path), check=True, timeout=300, capture_output=True)
    finally:
        server.terminate()
        server.wait(30)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["env_steps"] == 48
    assert 0 < summary["share_reward"] < 1 and 0 < summary["share_env"] < 1
    episodes = (out / "episodes.jsonl").read_text().splitlines()
    assert len(episodes) == 4  # 2 envs x 48 steps / 2 / 12
    assert (out / "curve.png").is_file()
