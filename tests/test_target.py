"""The flow's coordinates (model.target), the sampler's augmentations, inference overrides."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import moving_square, tiny_config, write_tiny_checkpoint
from dream2reward import RewardModel
from dream2reward.foundations.errors import InputError
from dream2reward.model.context import context_index_matrix, context_span
from dream2reward.model.episode_state import EpisodeState
from dream2reward.model.target import FlowTarget, TargetSpace
from dream2reward.training.sampler import TransitionSampler, simulate_camera


def test_displacement_target_is_the_scaled_step_from_the_start():
    g = torch.Generator().manual_seed(0)
    # an episode moving at a constant velocity: every κ-step displacement is κ·d
    d = torch.randn(3, 2, 2, generator=g)
    z = torch.stack([k * d for k in range(20)])
    target = FlowTarget(TargetSpace.DISPLACEMENT, (1, 2, 4)).fit([z])
    rms = float(d.pow(2).mean().sqrt())
    assert target.scale.tolist() == pytest.approx([rms, 2 * rms, 4 * rms], rel=1e-6)
    kappa = torch.tensor([1, 2, 4])
    z1, start = z[[5, 6, 8]], z[[4, 4, 4]]
    y = target.encode(z1, start, kappa)
    # y is the displacement in units of a typical κ-step motion: here exactly d / rms
    assert torch.allclose(y, (d / rms).expand_as(y), atol=1e-5)
    assert torch.allclose(target.decode(y, start, kappa), z1, atol=1e-5)  # inverse


def test_endpoint_target_is_the_identity():
    target = FlowTarget(TargetSpace.ENDPOINT, (1, 2))
    z1, start = torch.randn(2, 3, 2, 2), torch.randn(2, 3, 2, 2)
    kappa = torch.tensor([1, 2])
    assert torch.equal(target.encode(z1, start, kappa), z1)
    assert torch.equal(target.decode(z1, start, kappa), z1)


def test_still_history_dropout_repeats_the_start_latent():
    z = torch.arange(30.0).view(30, 1, 1, 1).expand(30, 2, 1, 1).contiguous()
    s = TransitionSampler([z], torch.zeros(1, 4), (1, 2), history=3, history_dropout=1.0)
    b = s.sample(16, torch.Generator().manual_seed(0))
    # every context is H copies of its newest latent z_{t-κ} (= t - κ here)
    assert torch.equal(b.history, b.history[:, -1:].expand_as(b.history))
    assert torch.equal(b.history[:, -1, 0, 0, 0], (b.z1[:, 0, 0, 0] - b.kappa))
    plain = TransitionSampler([z], torch.zeros(1, 4), (1, 2), history=3)
    p = plain.sample(16, torch.Generator().manual_seed(0))
    assert not torch.equal(p.history, p.history[:, -1:].expand_as(p.history))


def test_history_stride_spaces_the_context_out():
    """Context latents z_{t-κ-(H-1)s} .. z_{t-κ}, padded with z_0 before the episode start."""
    assert context_index_matrix(30, 8, 4, 8).tolist() == [0, 6, 14, 22]
    assert context_index_matrix(30, 8, 4).tolist() == [19, 20, 21, 22]  # the paper's s = 1
    ts, ks = np.array([30, 9, 40, 17]), np.array([8, 1, 16, 2])
    by_stride = {  # the starts t - κ are 22, 8, 24, 15
        1: [[19, 20, 21, 22], [5, 6, 7, 8], [21, 22, 23, 24], [12, 13, 14, 15]],
        3: [[13, 16, 19, 22], [0, 2, 5, 8], [15, 18, 21, 24], [6, 9, 12, 15]],
        8: [[0, 6, 14, 22], [0, 0, 0, 8], [0, 8, 16, 24], [0, 0, 7, 15]],
    }
    for s, rows in by_stride.items():
        assert context_index_matrix(ts, ks, 4, s).tolist() == rows
    assert context_span(4, 1, 8) == 4 + 8  # H + h: the ring buffer before strides
    assert context_span(4, 8, 8) == 3 * 8 + 8 + 1
    z = torch.arange(60.0).view(60, 1, 1, 1)  # grid step k holds value k
    b = TransitionSampler([z], torch.zeros(1, 4), (1, 2, 4), history=4, history_stride=5).sample(
        32, torch.Generator().manual_seed(0)
    )
    start = b.z1[:, 0, 0, 0] - b.kappa  # t - κ
    expect = (start[:, None] + 5 * torch.arange(-3, 1)[None]).clamp(min=0)
    assert torch.equal(b.history[:, :, 0, 0, 0], expect)
    # the streaming state (offline scoring and the server) builds the same contexts
    cfg = tiny_config(history_stride=3)
    state = EpisodeState(cfg, torch.zeros(4), progress_history=0)
    for k in range(20):
        state.push(state.place(k / cfg.fps), torch.full((1, 1, 1), float(k)))
        if k >= cfg.horizon:
            got = state.history(k)[:, 0, 0, 0].tolist()
            start = k - cfg.horizon  # t - h, then back in strides of 3, padded with z_0
            assert got == [max(start - 3 * j, 0) for j in reversed(range(cfg.history))]
    assert len(state.latents) == context_span(cfg.history, 3, cfg.horizon)  # the ring
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="history_stride"):
            tiny_config(history_stride=bad)
    with pytest.raises(ValueError, match="at most 256"):  # a replay would resend too much
        tiny_config(history=4, history_stride=81)


def test_simulated_camera_keeps_the_grid_and_interpolates_skipped_steps():
    z = torch.arange(28.0).view(28, 1, 1, 1)  # grid step k holds value k
    grid = 80 / 3  # 26.7 fps
    slow = simulate_camera(z, grid, 10.0)
    assert len(slow) == len(z)  # the same grid steps, filled
    # a linear episode stays linear under gap filling: every step is recovered
    assert torch.allclose(slow[:, 0, 0, 0], z[:, 0, 0, 0], atol=0.35)
    # the steps the 10 fps frames landed on carry real latents
    assert slow[3, 0, 0, 0] == z[3, 0, 0, 0] and slow[8, 0, 0, 0] == z[8, 0, 0, 0]
    # a non-linear episode is not: in-between steps are interpolations
    sq = simulate_camera(z**2, grid, 10.0)
    assert float(sq[1, 0, 0, 0]) == pytest.approx(9 / 3, rel=1e-6)  # between z0=0 and z3=9


def test_inference_overrides(tmp_path):
    ckpt = write_tiny_checkpoint(tmp_path / "m", tiny_config())
    clip = moving_square(12)
    base = RewardModel.load(ckpt).score_episode(clip, "push")
    paper = RewardModel.load(ckpt, inference={"eps_num": 1e-6}).score_episode(clip, "push")
    assert np.array_equal(base.raw, paper.raw, equal_nan=True)  # 1e-6 is the default here
    big = RewardModel.load(ckpt, inference={"eps_num": "1e3"})
    assert big.config.reward.eps_num == 1e3
    s = big.score_episode(clip, "push")
    v = s.valid
    assert np.all(np.abs(s.angular[v]) < np.abs(base.angular[v]))  # ε damps the cosine
    zero = RewardModel.load(ckpt, inference={"noise_scale": 0}).score_episode(clip, "push")
    assert not np.array_equal(zero.raw[v], base.raw[v])
    with pytest.raises(InputError, match="cannot override"):
        RewardModel.load(ckpt, inference={"width": 8})
    with pytest.raises(InputError, match="out of range"):
        RewardModel.load(ckpt, inference={"eps_rest": -1})


def test_deployment_horizon_is_an_inference_setting(tmp_path):
    """h may be any trained offset κ ∈ K at inference: the field was trained for each."""
    cfg = tiny_config()
    ckpt = write_tiny_checkpoint(tmp_path / "m", cfg)
    clip = moving_square(12)
    h = 8
    assert h in cfg.offsets and h != cfg.horizon
    s = RewardModel.load(ckpt, inference={"horizon": str(h)}).score_episode(clip, "push")
    assert s.valid.sum() == 12 - h and not s.valid[:h].any()
    base = RewardModel.load(ckpt).score_episode(clip, "push")
    assert not np.array_equal(s.raw[h:], base.raw[h:])
    with pytest.raises(InputError, match="must be one of K"):
        RewardModel.load(ckpt, inference={"horizon": 3})


def test_euler_steps_are_an_inference_setting(tmp_path):
    """Fewer Euler steps integrate the same field more coarsely: other rewards, same shape."""
    ckpt = write_tiny_checkpoint(tmp_path / "m")
    clip = moving_square(12)
    base = RewardModel.load(ckpt).score_episode(clip, "push")
    five = RewardModel.load(ckpt, inference={"ode_steps": "5"})
    assert five.config.ode_steps == 5
    s = five.score_episode(clip, "push")
    assert np.array_equal(s.valid, base.valid) and not np.array_equal(s.raw, base.raw)
    for bad in (0, 101):
        with pytest.raises(InputError, match=r"ode_steps must be in 1\.\.100"):
            RewardModel.load(ckpt, inference={"ode_steps": bad})


def test_displacement_checkpoint_round_trip(tmp_path):
    from dream2reward.model.checkpoint import load_weights

    cfg = tiny_config(target=TargetSpace.DISPLACEMENT)
    ckpt = write_tiny_checkpoint(tmp_path / "d", cfg)
    w = load_weights(ckpt)
    assert w.config.target is TargetSpace.DISPLACEMENT and w.target.space is cfg.target
    s = RewardModel.load(ckpt).score_episode(moving_square(12), "push")
    assert s.valid.sum() == 12 - cfg.horizon
