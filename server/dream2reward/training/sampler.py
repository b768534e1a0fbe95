"""Sampling multi-horizon rectified-flow examples from positive episodes' grid latents.

One example: an offset κ ~ U(K), then an endpoint t uniformly over every (episode, t) with
t - κ ≥ 0 (episodes shorter than κ + 1 steps cannot supply that κ), its context
z_{t-κ-H+1 .. t-κ} (padded with z_0) and target z_t^+. All randomness comes from one
torch.Generator, so a resumed run draws exactly the batches an uninterrupted run would.
"""

from __future__ import annotations

import numpy as np
import torch

from dream2reward.model.context import context_index_matrix
from dream2reward.model.update import FlowBatch


class TransitionSampler:
    def __init__(
        self,
        episodes: list[torch.Tensor],
        goals: torch.Tensor,
        offsets: tuple[int, ...],
        history: int,
    ):
        """episodes: normalised grid latents (K_i, C, h, w); goals: (num_episodes, D_g)."""
        self.latents = torch.cat(episodes)  # (ΣK_i, C, h, w)
        lengths = np.array([len(e) for e in episodes])
        self.starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self.lengths, self.goals, self.history = lengths, goals, history
        self.offsets = tuple(k for k in offsets if (lengths > k).any())
        if not self.offsets:
            raise ValueError("episodes are too short for any training offset")
        # per κ: cumulative count of valid endpoints over episodes
        self.cum = {k: np.cumsum(np.maximum(lengths - k, 0)) for k in self.offsets}

    def sample(self, n: int, gen: torch.Generator) -> FlowBatch:
        ks = np.array(self.offsets)[torch.randint(len(self.offsets), (n,), generator=gen).numpy()]
        ep, t = np.empty(n, np.int64), np.empty(n, np.int64)
        for i, k in enumerate(ks):
            cum = self.cum[k]
            u = int(torch.randint(int(cum[-1]), (1,), generator=gen))
            e = int(np.searchsorted(cum, u, side="right"))
            ep[i] = e
            t[i] = k + u - (cum[e - 1] if e else 0)
        ctx = context_index_matrix(t, ks, self.history) + self.starts[ep][:, None]  # (n, H)
        return FlowBatch(
            z1=self.latents[torch.from_numpy(self.starts[ep] + t)],
            history=self.latents[torch.from_numpy(ctx)],
            kappa=torch.from_numpy(ks),
            goal=self.goals[torch.from_numpy(ep)],
        )
