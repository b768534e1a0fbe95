"""The flow's coordinates: which variable y rectified flow transports the noise into.

For the transition from z_{t-κ} (the newest context latent) to the endpoint z^+ = z_t:

    endpoint       y = z^+                         ẑ^+ = x_1                 (the paper)
    displacement   y = (z^+ - z_{t-κ}) / s_κ       ẑ^+ = z_{t-κ} + s_κ · x_1

s_κ is the root-mean-square element of the training displacements at offset κ (fitted once,
stored in the checkpoint). Both predict the endpoint latent and score v = ẑ^+ - z_{t-h}; the
displacement frame centres the prior N(0, I) on the start and scales it to a typical
κ-step motion, so an imprecise field errs by a fraction of a motion, not of the latent's
whole range (in the endpoint frame the sampled endpoint carries static-scene error into v,
which is what made predicted displacements several times too long).
"""

from __future__ import annotations

from enum import Enum

import torch
from torch import nn


class TargetSpace(str, Enum):
    ENDPOINT = "endpoint"
    DISPLACEMENT = "displacement"


class FlowTarget(nn.Module):
    """Maps endpoints to flow variables and back; elementwise, so row-wise (batch-invariant)."""

    def __init__(self, space: TargetSpace, offsets: tuple[int, ...]):
        super().__init__()
        self.space = TargetSpace(space)
        self.offsets = tuple(offsets)
        self.register_buffer("scale", torch.ones(len(self.offsets)))  # s_κ, in offset order

    @torch.no_grad()
    def fit(self, episodes: list[torch.Tensor]) -> FlowTarget:
        """episodes: normalised grid latents (K_i, C, h, w); s_κ = RMS of z_t - z_{t-κ}."""
        for i, k in enumerate(self.offsets):
            total, count = 0.0, 0
            for z in episodes:
                if len(z) > k:
                    d = (z[k:] - z[:-k]).double()
                    total += float((d * d).sum())
                    count += d.numel()
            if count:
                self.scale[i] = max(total / count, 1e-12) ** 0.5
        return self

    def _s(self, kappa: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        idx = torch.tensor([self.offsets.index(int(k)) for k in kappa])
        return self.scale[idx].view(-1, *([1] * (like.dim() - 1)))

    def encode(self, z1: torch.Tensor, start: torch.Tensor, kappa: torch.Tensor) -> torch.Tensor:
        """Endpoints z^+ (N, C, h, w), starts z_{t-κ} (N, C, h, w), κ (N,) -> y."""
        if self.space is TargetSpace.ENDPOINT:
            return z1
        return (z1 - start) / self._s(kappa, z1)

    def decode(self, x1: torch.Tensor, start: torch.Tensor, kappa: torch.Tensor) -> torch.Tensor:
        """Flow outputs x_1 -> predicted endpoints ẑ^+."""
        if self.space is TargetSpace.ENDPOINT:
            return x1
        return start + self._s(kappa, x1) * x1
