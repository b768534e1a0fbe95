"""One optimisation step of the field, and the EMA of its weights used at inference."""

from __future__ import annotations

import copy
from dataclasses import dataclass

import torch

from dream2reward.model.field import VelocityField
from dream2reward.model.flow import flow_matching_loss


@dataclass(frozen=True)
class FlowBatch:
    """Training examples in normalised latent space."""

    z1: torch.Tensor  # (N, C, h, w) endpoint latents z_t^+
    history: torch.Tensor  # (N, H, C, h, w) context latents z_{t-κ-H+1 .. t-κ}
    kappa: torch.Tensor  # (N,) offsets κ
    goal: torch.Tensor  # (N, D_g) goal embeddings (zeros without language)


class EMA:
    """Exponential moving average of a module's parameters (buffers are copied)."""

    def __init__(self, model: torch.nn.Module, decay: float):
        self.decay = decay
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        for e, p in zip(self.model.parameters(), model.parameters(), strict=True):
            e.mul_(self.decay).add_(p.detach(), alpha=1.0 - self.decay)
        for e, b in zip(self.model.buffers(), model.buffers(), strict=True):
            e.copy_(b)


def train_step(
    field: VelocityField,
    optimizer: torch.optim.Optimizer,
    batch: FlowBatch,
    generator: torch.Generator | None = None,
    grad_clip: float = 1.0,
) -> float:
    """L_FM on one batch, backward, clip the gradient norm, step. Returns the loss."""
    field.train()
    optimizer.zero_grad(set_to_none=True)
    loss = flow_matching_loss(field, batch.z1, batch.history, batch.kappa, batch.goal, generator)
    loss.backward()
    if grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(field.parameters(), grad_clip)
    optimizer.step()
    return float(loss.detach())
