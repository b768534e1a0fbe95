"""Per-channel affine latent normalisation, fitted on training latents, stored in checkpoints.

n(z) = (z - μ_c) / σ_c per visual channel c (σ_c floored at 1e-3·median σ so that dead
channels are not amplified into noise); invertible: z = n(z)·σ_c + μ_c.

Space of comparison: the flow is trained, sampled and *scored* in this normalised space.
Both displacements u = n(z_t) - n(z_{t-h}) and v = x_1 - n(z_{t-h}) live there, so every
channel counts in proportion to its own typical range rather than its raw activation scale.
"""

from __future__ import annotations

import torch
from torch import nn


class LatentNormalizer(nn.Module):
    def __init__(self, channels: int):
        super().__init__()
        self.register_buffer("mean", torch.zeros(channels))
        self.register_buffer("std", torch.ones(channels))

    @torch.no_grad()
    def fit(self, latents: torch.Tensor) -> LatentNormalizer:
        """latents: (N, C, h, w) sample of training latents."""
        x = latents.double().transpose(0, 1).reshape(latents.shape[1], -1)  # (C, N·h·w)
        mean, std = x.mean(1), x.std(1)
        std = torch.clamp(std, min=1e-3 * float(std.median()) + 1e-12)
        self.mean.copy_(mean.float())
        self.std.copy_(std.float())
        return self

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return (z - self.mean[:, None, None]) / self.std[:, None, None]

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std[:, None, None] + self.mean[:, None, None]
