"""The denoising-energy control (paper §Ablation): the same frozen encoders, context and
trained field, but the reward is replaced by the flow-matching loss at the observed
endpoint, r_t = -E_τ,ε ‖v_θ(x_τ, τ | c_t) - (y_t - ε)‖², x_τ = (1-τ)ε + τ y_t, with y_t the
observed endpoint in the flow's coordinates (model.target), ε the frozen global noise and
τ ∈ {0.2, 0.4, 0.6, 0.8} (deterministic)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

from dream2reward.model.context import context_index_matrix
from dream2reward.model.flow import interpolate, velocity_target
from dream2reward.model.reward_model import EpisodeInput, RewardModel
from dream2reward.model.scores import EpisodeScores
from dream2reward.training.latent_cache import grid_latents

TAUS = (0.2, 0.4, 0.6, 0.8)


@torch.no_grad()
def denoising_energy(
    model: RewardModel, episodes: Sequence[EpisodeInput], batch_size: int = 64
) -> list[EpisodeScores]:
    eng, cfg = model.engine, model.config
    out = []
    for e in episodes:
        frames = np.asarray(e.frames)
        s = model.placement(e)
        valid = s.grid_step >= cfg.horizon
        z = eng.normalizer(grid_latents(eng.vision, frames, s.timestamps, cfg.fps, batch_size))
        steps = [int(k) for k in s.grid_step[valid]]
        raw = np.full(len(frames), np.nan)
        goal = eng.goal(e.task)
        energies = []
        for b in range(0, len(steps), batch_size):
            ks = steps[b : b + batch_size]
            idx = context_index_matrix(
                np.array(ks), np.full(len(ks), cfg.horizon), cfg.history, cfg.history_stride
            )
            hist = z[torch.from_numpy(idx)]
            kappa = torch.full((len(ks),), cfg.horizon)
            z1 = eng.target.encode(z[torch.tensor(ks)], hist[:, -1], kappa)
            eps = eng.noise.expand_as(z1)
            total = torch.zeros(len(ks), dtype=torch.float64)
            for tau in TAUS:
                t = torch.full((len(ks),), tau)
                v = eng.field(interpolate(eps, z1, t), t, hist, kappa, goal.expand(len(ks), -1))
                total += ((v - velocity_target(eps, z1)) ** 2).flatten(1).mean(1).double()
            energies.append(total / len(TAUS))
        if steps:
            raw[valid] = -torch.cat(energies).numpy()
        out.append(EpisodeScores.native(e.task, s.timestamps, s.grid_step, valid, raw))
    return out
