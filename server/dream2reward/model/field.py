"""The velocity field v_θ(x_τ, τ | c): the only trainable part of Dream2Reward.

Architecture (suited to spatial latents, trainable on a CPU): a residual conv net over the
latent grid. Input: x_τ and the H context latents stacked on channels, (N, (H+1)·C, h, w),
mixed by a 1×1 conv into `width` channels plus a learned positional embedding. `depth`
residual blocks (GroupNorm → FiLM → SiLU → 3×3 conv, twice) are modulated by a
conditioning vector built from the goal embedding g, sinusoidal τ and sinusoidal κ.
A zero-initialised 1×1 conv maps back to C channels (the velocity). Sizes with C=112, 8×8,
H=4: width 64 / depth 4 (v1) 0.87 M parameters; width 128 / depth 4 (v2 to v2.2) 2.1 M;
width 192 / depth 4 (the embedded default since v3) 3.9 M. Width 128 trains at ~3.7 steps/s
(batch 64) on one CPU core, width 192 at ~1.6; a prediction costs ~7 ms at width 128 and
~16.5 ms at width 192 at the default's 5 Euler steps (twice that at the paper's 10), one
thread.

Numerics: at inference the field is only called at call sizes verified batch-invariant
(foundations.batch_invariance), so a sample's output never depends on its batch-mates; `RowLinear`
keeps the conditioning MLP row-wise in eval mode, which also lets the engine compute a goal's
`modulation` once for all Euler steps.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from dream2reward.model.config import FieldConfig


class RowLinear(nn.Linear):
    """nn.Linear whose eval-mode result for a row is independent of the other rows.

    BLAS picks different kernels (and summation orders) for different batch sizes; an
    elementwise product and a last-dim sum does not. Training uses the fast BLAS path.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.training:
            return F.linear(x, self.weight, self.bias)
        return (x.unsqueeze(-2) * self.weight).sum(-1) + self.bias


def sinusoidal(x: torch.Tensor, dim: int, max_period: float) -> torch.Tensor:
    """(N,) -> (N, dim) fixed sinusoidal features (non-trainable)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32) / half)
    args = x.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=1)


class FiLMBlock(nn.Module):
    def __init__(self, width: int, cond_dim: int):
        super().__init__()
        groups = math.gcd(8, width)
        self.norm1 = nn.GroupNorm(groups, width)
        self.conv1 = nn.Conv2d(width, width, 3, padding=1)
        self.norm2 = nn.GroupNorm(groups, width)
        self.conv2 = nn.Conv2d(width, width, 3, padding=1)
        self.film = RowLinear(cond_dim, 4 * width)
        nn.init.zeros_(self.film.weight)
        nn.init.zeros_(self.film.bias)

    def forward(self, x: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """x: (N, W, h, w); film: (N, 4W) = self.film(cond), the FiLM scales and shifts."""
        s1, b1, s2, b2 = film[:, :, None, None].chunk(4, dim=1)  # (N, W, 1, 1) each
        y = self.conv1(F.silu(self.norm1(x) * (1 + s1) + b1))
        y = self.conv2(F.silu(self.norm2(y) * (1 + s2) + b2))
        return x + y


class VelocityField(nn.Module):
    def __init__(
        self,
        latent_shape: tuple[int, int, int],
        history: int,
        text_dim: int,
        cfg: FieldConfig,
        max_offset: int = 16,
    ):
        super().__init__()
        c, h, w = latent_shape
        self.cfg, self.latent_shape, self.history = cfg, latent_shape, history
        self.max_offset = max_offset
        self.inp = nn.Conv2d((history + 1) * c, cfg.width, 1)
        self.pos = nn.Parameter(torch.zeros(1, cfg.width, h, w))
        self.goal = RowLinear(text_dim, cfg.cond_dim)
        self.cond1 = RowLinear(cfg.cond_dim + 2 * cfg.freq_dim, cfg.cond_dim)
        self.cond2 = RowLinear(cfg.cond_dim, cfg.cond_dim)
        self.blocks = nn.ModuleList(FiLMBlock(cfg.width, cfg.cond_dim) for _ in range(cfg.depth))
        self.out_norm = nn.GroupNorm(math.gcd(8, cfg.width), cfg.width)
        self.out = nn.Conv2d(cfg.width, c, 1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def condition(self, tau: torch.Tensor, kappa: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """(N,), (N,), (N, D_g) -> (N, cond_dim)."""
        f = self.cfg.freq_dim
        feats = torch.cat(
            [
                self.goal(goal),
                sinusoidal(tau * 1000.0, f, 10000.0),
                sinusoidal(kappa.float(), f, 4.0 * self.max_offset),
            ],
            dim=1,
        )
        return self.cond2(F.silu(self.cond1(feats)))

    def modulation(
        self, tau: torch.Tensor, kappa: torch.Tensor, goal: torch.Tensor
    ) -> torch.Tensor:
        """FiLM parameters of every block, (N, depth, 4W): all that depends on (τ, κ, g).

        Row-wise (RowLinear in eval mode), so one goal's schedule over the Euler steps can be
        computed once and reused bitwise (RewardEngine caches it per goal)."""
        cond = self.condition(tau, kappa, goal)
        return torch.stack([block.film(cond) for block in self.blocks], dim=1)

    def trunk(self, x: torch.Tensor, history: torch.Tensor, film: torch.Tensor) -> torch.Tensor:
        """The conv net given precomputed `modulation` rows: (N, C, h, w) -> velocity."""
        y = self.inp(torch.cat([x, history.flatten(1, 2)], dim=1)) + self.pos
        for i, block in enumerate(self.blocks):
            y = block(y, film[:, i])
        return self.out(F.silu(self.out_norm(y)))

    def forward(
        self,
        x: torch.Tensor,
        tau: torch.Tensor,
        history: torch.Tensor,
        kappa: torch.Tensor,
        goal: torch.Tensor,
    ) -> torch.Tensor:
        """x: (N, C, h, w), tau: (N,), history: (N, H, C, h, w), kappa: (N,), goal: (N, D_g)
        -> velocity (N, C, h, w)."""
        return self.trunk(x, history, self.modulation(tau, kappa, goal))
