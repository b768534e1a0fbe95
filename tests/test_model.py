"""Offline scorer: validity, causality, determinism, batch invariance, input errors."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from conftest import moving_square, same
from dream2reward import EpisodeInput
from dream2reward.foundations.errors import InputError
from dream2reward.model.episode_state import EpisodeState


def test_first_h_steps_are_invalid_not_zero(tiny_model, clip):
    s = tiny_model.score_episode(clip, "push the square")
    h = tiny_model.config.horizon
    assert not s.valid[:h].any() and s.valid[h:].all()
    assert np.isnan(s.raw[:h]).all() and np.isfinite(s.raw[h:]).all()
    assert np.all(np.abs(s.raw[h:]) <= 1)
    assert np.isnan(s.normalized).all()  # uncalibrated: NaN, never a made-up number


def test_components_are_consistent(tiny_model, clip):
    s = tiny_model.score_episode(clip, "push the square")
    v = s.valid
    expect = np.clip(s.angular[v] * s.magnitude[v] - 0.3 * (1 - s.magnitude[v]), -1, 1)
    assert np.allclose(s.raw[v], expect, atol=1e-12)
    assert np.allclose(s.magnitude[v], np.exp(-np.abs(s.log_ratio[v])))


def test_determinism_bitwise(tiny_model, clip):
    a = tiny_model.score_episode(clip, "push the square")
    b = tiny_model.score_episode(clip.copy(), "push the square")
    for f in ("raw", "angular", "magnitude", "log_ratio"):
        assert same(getattr(a, f), getattr(b, f))


def test_batched_equals_single_bitwise(any_model):
    tiny_model = any_model
    eps = [
        EpisodeInput(moving_square(n, seed=i), f"task {i % 2}")
        for i, n in enumerate([5, 12, 16, 3, 9])
    ]
    singles = [tiny_model.score_episode(e.frames, e.task) for e in eps]
    for bs in (1, 2, 7, 64):
        batched = tiny_model.score_episodes(eps, batch_size=bs)
        for s, b in zip(singles, batched, strict=True):
            assert same(s.raw, b.raw) and same(s.angular, b.angular)


def test_causality_rewards_ignore_the_future(tiny_model, clip):
    base = tiny_model.score_episode(clip, "push the square")
    for t in (2, 6, 11):
        changed = clip.copy()
        changed[t + 1 :] = 255 - changed[t + 1 :]
        s = tiny_model.score_episode(changed, "push the square")
        assert same(s.raw[: t + 1], base.raw[: t + 1])
        assert not same(s.raw[t + 1 :], base.raw[t + 1 :])


def _predictions(model, frames, task):
    """Δẑ⁺_t for every target t, replaying frames through the streaming state machine."""
    eng = model.engine
    state = EpisodeState(model.config, eng.goal(task), progress_history=eng.progress_history)
    out = {}
    for i, f in enumerate(frames):
        new = state.push(state.place(i / model.config.fps), eng.encode(f[None])[0])
        for target in state.ahead_targets(new):
            x1 = eng.predict(state.history(target)[None], state.goal[None])[0]
            out[target] = x1 - state.latents[target - model.config.horizon]
    return out


def test_causality_prediction_uses_frames_up_to_t_minus_h_only(tiny_model, clip):
    h = tiny_model.config.horizon
    base = _predictions(tiny_model, clip, "push the square")
    for t in (3, 8, 12):
        changed = clip.copy()
        changed[t - h + 1 :] = 0  # everything after the transition start
        pred = _predictions(tiny_model, changed, "push the square")
        assert torch.equal(pred[t], base[t])
        assert not torch.equal(pred[t + 1], base[t + 1])


def test_streamed_state_machine_equals_offline(any_model, clip):
    """Frame-by-frame with precompute gives the offline numbers exactly."""
    tiny_model = any_model
    s = tiny_model.score_episode(clip, "push the square")
    preds = _predictions(tiny_model, clip, "push the square")
    eng, h = tiny_model.engine, tiny_model.config.horizon
    z = eng.encode(clip)
    for t in range(h, len(clip)):
        terms = eng.readout(z[t : t + 1], z[t - h : t - h + 1], (preds[t] + z[t - h])[None])
        assert float(terms.raw[0]) == s.raw[t]


def test_timestamps_and_off_grid_frames(tiny_model):
    frames = moving_square(12)
    ts = np.arange(12) / 20.0  # 20 Hz onto the 10 fps grid: every other frame is off-grid
    s = tiny_model.score_episode(frames, "push", timestamps=ts)
    assert list(s.grid_step) == [0, -1, 1, -1, 2, -1, 3, -1, 4, -1, 5, -1]
    assert not s.valid[1::2].any() and s.valid[4::2].all()
    on_grid = tiny_model.score_episode(frames[::2], "push")
    assert same(s.raw[::2], on_grid.raw)


def test_language_changes_the_reward(tiny_model, clip):
    a = tiny_model.score_episode(clip, "push the square")
    b = tiny_model.score_episode(clip, "stack the blocks")
    assert not same(a.raw, b.raw)


@pytest.mark.parametrize(
    "frames, match",
    [
        (np.zeros((4, 8, 8), np.uint8), "shape"),
        (np.zeros((4, 8, 8, 3), np.float32), "uint8"),
        (np.zeros((0, 8, 8, 3), np.uint8), "shape"),
        ([[1, 2]], "shape"),
    ],
)
def test_bad_frames_are_typed_errors(tiny_model, frames, match):
    with pytest.raises(InputError, match=match):
        tiny_model.score_episode(frames, "push")


def test_bad_task_and_timestamps(tiny_model, clip):
    with pytest.raises(InputError, match="task"):
        tiny_model.score_episode(clip, "  ")
    with pytest.raises(InputError, match="timestamps"):
        tiny_model.score_episode(clip, "push", timestamps=np.arange(3.0))
    with pytest.raises(InputError, match="increase"):
        tiny_model.score_episode(clip, "push", timestamps=np.zeros(len(clip)))


@pytest.mark.parametrize("threads", [1, 2])
def test_engine_is_batch_invariant_at_any_thread_count(any_model, threads):
    """Whatever a frame is batched with, its latent and prediction are bitwise the same."""
    tiny_model = any_model
    eng = tiny_model.engine
    before = eng.threads
    eng.threads = threads
    try:
        frames = moving_square(19)
        full = eng.encode(list(frames))
        for n in (1, 2, 3, 7, 16, 19):
            assert torch.equal(eng.encode(list(frames[:n])), full[:n])
        assert torch.equal(eng.encode(list(frames[5:12])), full[5:12])
        g = torch.Generator().manual_seed(0)
        hist = torch.randn(19, 4, *tiny_model.config.latent_shape, generator=g)
        goal = torch.randn(19, tiny_model.config.text_dim, generator=g)
        ref = torch.cat([eng.predict(hist[i : i + 1], goal[i : i + 1]) for i in range(19)])
        for n in (2, 5, 16, 19):
            assert torch.equal(eng.predict(hist[:n], goal[:n]), ref[:n])
        z = full[:, None].expand(19, 3, *full.shape[1:])
        one = [
            eng.readout(z[i : i + 1, 0], z[i : i + 1, 1] * 0.5, z[i : i + 1, 2] * 2).raw
            for i in range(19)
        ]
        assert torch.equal(eng.readout(z[:, 0], z[:, 1] * 0.5, z[:, 2] * 2).raw, torch.cat(one))
    finally:
        eng.threads = before


def test_traced_networks_equal_eager_bitwise(tiny_model, tiny_ckpt):
    """The engine runs its networks as TorchScript traces; the numbers are eager's, bit for bit
    (so training latents, offline scoring and the server agree whichever path they took)."""
    from dream2reward import RewardModel

    eager = RewardModel.load(tiny_ckpt, graphs=False).engine
    eng = tiny_model.engine
    frames = list(moving_square(5))
    g = torch.Generator().manual_seed(1)
    hist = torch.randn(3, 4, *tiny_model.config.latent_shape, generator=g)
    goal = torch.stack([eng.goal("push"), eng.goal("pull"), eng.goal("push")])
    for _ in range(4):  # the JIT profiles the first calls and optimises later ones
        assert torch.equal(eng.encode(frames), eager.encode(frames))
        assert torch.equal(eng.predict(hist, goal), eager.predict(hist, goal))
    encoder, trunk = eng.frames.network.graph, eng.trunk.graph
    assert encoder.enabled and encoder.traced_shapes, "the encoder was not traced"
    assert trunk.enabled and trunk.traced_shapes, "the field was not traced"
    assert not eager.trunk.graph.enabled and not eager.trunk.graph.traced_shapes
    # the per-goal FiLM schedule is what the field computes from (τ, κ, g) inside a batch
    taus = torch.tensor([0.0, 0.5])
    kappa = torch.full((2,), tiny_model.config.horizon)
    film = eng.field.modulation(taus, kappa, goal[:1].expand(2, -1))
    assert torch.equal(eng.schedule(goal[0])[[0, len(eng.schedule(goal[0])) // 2]], film)


def test_episodes_of_different_frame_sizes_score_together(tiny_model):
    small, large = moving_square(6, size=64), moving_square(6, size=96)
    both = tiny_model.score_episodes(
        [EpisodeInput(small, "push the square"), EpisodeInput(large, "push the square")]
    )
    assert same(both[0].raw, tiny_model.score_episode(small, "push the square").raw)
    assert same(both[1].raw, tiny_model.score_episode(large, "push the square").raw)


def test_offline_gap_is_bounded(tiny_model):
    from dream2reward.model.grid import GridGapError

    clip = moving_square(4)
    fps = tiny_model.config.fps
    ok = np.array([0.0, 1.0, 2.0, 2.0 + 59.0])  # a 59 s pause: filled, just under the limit
    assert tiny_model.score_episode(clip, "push", timestamps=ok).valid[-1]
    with pytest.raises(GridGapError, match="at most"):
        tiny_model.score_episode(clip, "push", timestamps=np.array([0.0, 1.0, 2.0, 1e9]))
    assert tiny_model.max_gap_s * fps >= 59 * fps
