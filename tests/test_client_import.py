"""The client distribution never imports torch."""

from __future__ import annotations

import subprocess
import sys


def test_client_import_leaves_torch_out():
    code = (
        "import sys, dream2reward_client; "
        "bad = [m for m in ('torch', 'dream2reward', 'transformers') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_a_server_without_history_stride_reads_as_stride_one():
    """ModelInfo from a server older than `history_stride` (field 25 unset): stride 1, and a
    replay keeps H + h grid frames, as before."""
    from dream2reward_client.convert import model_info
    from dream2reward_client.proto import pb

    info = model_info(pb.ModelInfo(history=4, horizon=8))
    assert info.history_stride == 1 and info.context_span == 4 + 8
    assert model_info(pb.ModelInfo(history=4, horizon=8, history_stride=8)).context_span == 33


def test_the_gymnasium_wrappers_leave_torch_out_too():
    """Dream2RewardWrapper, GridCamera and the gymnasium.vector wrapper need gymnasium only (the
    SB3 wrapper, dream2reward_client.sb3, is the one module that brings torch, via SB3)."""
    code = (
        "import sys, dream2reward_client.gym, dream2reward_client.vector; "
        "bad = [m for m in ('torch', 'dream2reward', 'stable_baselines3') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_the_wrappers_do_not_take_gymnasiums_class_names():
    """gymnasium has RewardWrapper and vector.VectorRewardWrapper: ours are named apart, and the
    old names still import, with a DeprecationWarning naming the new one."""
    import gymnasium as gym
    import pytest

    from dream2reward_client import gym as d2r_gym
    from dream2reward_client import vector

    ours = {d2r_gym.Dream2RewardWrapper.__name__, vector.Dream2RewardVectorWrapper.__name__}
    assert ours.isdisjoint({gym.RewardWrapper.__name__, gym.vector.VectorRewardWrapper.__name__})
    with pytest.warns(DeprecationWarning, match="Dream2RewardWrapper"):
        assert d2r_gym.RewardWrapper is d2r_gym.Dream2RewardWrapper
    with pytest.warns(DeprecationWarning, match="Dream2RewardVectorWrapper"):
        assert vector.VectorRewardWrapper is vector.Dream2RewardVectorWrapper
