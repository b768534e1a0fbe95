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

from collections.abc import Callable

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


def euler_times(steps: int) -> list[float]:
    """The Euler grid τ_k = k · Δτ, k = 0 .. steps-1 (Δτ = 1/steps)."""
    dt = 1.0 / steps
    return [k * dt for k in range(steps)]


def euler_integrate(
    velocity: Callable[[torch.Tensor, int], torch.Tensor], x0: torch.Tensor, steps: int
) -> torch.Tensor:
    """x ← x + Δτ · velocity(x, k) for k = 0 .. steps-1, from x0 -> x_1 (velocity at τ_k).
    Differentiable (training.distill backpropagates through it); samplers call it under
    no_grad."""
    x = x0
    dt = 1.0 / steps
    for k in range(steps):
        x = x + dt * velocity(x, k)
    return x


def euler_flow(
    field: VelocityField,
    x0: torch.Tensor,
    history: torch.Tensor,
    kappa: torch.Tensor,
    goal: torch.Tensor,
    steps: int,
) -> torch.Tensor:
    """Integrate dx/dτ = v_θ(x, τ | c) from x0 (N, C, h, w) at τ=0 to τ=1 -> x_1, with the
    field in its own mode (differentiable: training.distill trains through it)."""
    taus = euler_times(steps)

    def velocity(x: torch.Tensor, k: int) -> torch.Tensor:
        return field(x, torch.full((len(x),), taus[k]), history, kappa, goal)

    return euler_integrate(velocity, x0, steps)


# The sampler: euler_flow without gradients.
euler_sample = torch.no_grad()(euler_flow)
