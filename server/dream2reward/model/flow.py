"""Rectified flow: the interpolation, the training loss and the deterministic sampler.

Time convention (used everywhere): τ ∈ [0, 1], τ = 0 is noise ε ~ N(0, I), τ = 1 is the
successful endpoint latent z^+ (in the normalised latent space, see model.normalizer):

    x_τ = (1 - τ) ε + τ z^+              interpolation
    u   = z^+ - ε                        constant velocity target
    L_FM = E ‖v_θ(x_τ, τ | c_{t,κ}) - u‖²   (mean over latent elements)

Sampling (Eq. flow_generation): x_0 is the frozen global noise tensor, then `steps`
explicit Euler steps x ← x + Δτ · v_θ(x, τ | c), τ = k/steps, k = 0 .. steps-1; returns x_1.
"""

from __future__ import annotations

import torch

from dream2reward.model.field import VelocityField


def interpolate(eps: torch.Tensor, z1: torch.Tensor, tau: torch.Tensor) -> torch.Tensor:
    """x_τ = (1-τ) ε + τ z^+ ; tau: (N,)."""
    t = tau.view(-1, *([1] * (z1.dim() - 1)))
    return (1 - t) * eps + t * z1


def velocity_target(eps: torch.Tensor, z1: torch.Tensor) -> torch.Tensor:
    """u = z^+ - ε."""
    return z1 - eps


def flow_matching_loss(
    field: VelocityField,
    z1: torch.Tensor,
    history: torch.Tensor,
    kappa: torch.Tensor,
    goal: torch.Tensor,
    generator: torch.Generator | None = None,
) -> torch.Tensor:
    """L_FM for a batch of endpoints z1 (N, C, h, w) with contexts (history, κ, goal)."""
    eps = torch.randn(z1.shape, generator=generator)
    tau = torch.rand(len(z1), generator=generator)
    pred = field(interpolate(eps, z1, tau), tau, history, kappa, goal)
    return torch.mean((pred - velocity_target(eps, z1)) ** 2)


@torch.no_grad()
def euler_sample(
    field: VelocityField,
    x0: torch.Tensor,
    history: torch.Tensor,
    kappa: torch.Tensor,
    goal: torch.Tensor,
    steps: int,
) -> torch.Tensor:
    """Integrate dx/dτ = v_θ(x, τ | c) from x0 (N, C, h, w) at τ=0 to τ=1 -> x_1."""
    x = x0
    dt = 1.0 / steps
    for k in range(steps):
        tau = torch.full((len(x),), k * dt)
        x = x + dt * field(x, tau, history, kappa, goal)
    return x
