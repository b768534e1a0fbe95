"""Sampling multi-horizon rectified-flow examples from positive episodes' grid latents.

One example: an offset κ ~ U(K), then an endpoint t uniformly over every (episode, t) with
t - κ ≥ 0 (episodes shorter than κ + 1 steps cannot supply that κ), its context
z_{t-κ-(H-1)s} .. z_{t-κ} at history stride s (padded with z_0; model.context) and target
z_t^+, given to the flow in the coordinates of the model's `FlowTarget`. With
`history_dropout` p, a fraction p of the contexts is replaced by a still history (H copies
of z_{t-κ}), so the field must predict from the state it sees, not only continue the motion
of the history. All randomness comes from one torch.Generator,
so a resumed run draws exactly the batches an uninterrupted run would.

`simulate_camera` re-times an episode's grid latents as a slower camera would deliver them
(frames at another rate, placed on the grid by `GridClock`, skipped steps interpolated as the
server does), for frame-rate augmentation.
"""

from __future__ import annotations

import numpy as np
import torch

from dream2reward.model.context import context_index_matrix
from dream2reward.model.grid import GridClock, gap_fill
from dream2reward.model.target import FlowTarget, TargetSpace
from dream2reward.model.update import FlowBatch


class TransitionSampler:
    def __init__(
        self,
        episodes: list[torch.Tensor],
        goals: torch.Tensor,
        offsets: tuple[int, ...],
        history: int,
        target: FlowTarget | None = None,
        history_dropout: float = 0.0,
        history_stride: int = 1,
    ):
        """episodes: normalised grid latents (K_i, C, h, w); goals: (num_episodes, D_g)."""
        self.target = target or FlowTarget(TargetSpace.ENDPOINT, offsets)
        self.history_dropout = history_dropout
        self.latents = torch.cat(episodes)  # (ΣK_i, C, h, w)
        lengths = np.array([len(e) for e in episodes])
        self.starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self.lengths, self.goals, self.history = lengths, goals, history
        self.history_stride = history_stride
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
        ctx = context_index_matrix(t, ks, self.history, self.history_stride)
        ctx = ctx + self.starts[ep][:, None]  # (n, H)
        history = self.latents[torch.from_numpy(ctx)]  # (n, H, C, h, w)
        kappa = torch.from_numpy(ks)
        if self.history_dropout > 0:
            still = torch.rand(n, generator=gen) < self.history_dropout
            history[still] = history[still][:, -1:].expand(-1, self.history, -1, -1, -1)
        z1 = self.latents[torch.from_numpy(self.starts[ep] + t)]
        return FlowBatch(
            z1=self.target.encode(z1, history[:, -1], kappa),
            history=history,
            kappa=kappa,
            goal=self.goals[torch.from_numpy(ep)],
        )


def simulate_camera(z: torch.Tensor, grid_fps: float, camera_fps: float) -> torch.Tensor:
    """Grid latents (K, C, h, w) -> the grid latents a camera at `camera_fps` would give: its
    frames at n / camera_fps take the latent of the nearest grid step, then are placed and
    gap-filled exactly as the server places a stream (model.grid)."""
    times = np.arange(0.0, (len(z) - 1) / grid_fps + 1e-9, 1.0 / camera_fps)
    clock = GridClock(grid_fps)
    out: dict[int, torch.Tensor] = {}
    last = None
    for t in times:
        p = clock.place(t)
        if p.step is None:
            continue
        zt = z[min(round(float(t) * grid_fps), len(z) - 1)]
        if last is not None:
            out.update(gap_fill(last[0], last[1], p.step, zt))
        out[p.step] = zt
        last = (p.step, zt)
    return torch.stack([out[k] for k in range(len(out))])
