"""Per-episode streaming state: the grid clock, a ring buffer of latents, kept predictions.

Used identically by offline scoring and by the server, so both produce the same numbers. It
does no model work itself: callers encode frames and integrate the field (in batches across
episodes) and hand the results back. What it hands out for that work are small frozen
values: a `Context` to integrate, a `Transition` to read out.

Not thread-safe, on purpose: an episode has one owner at a time. Offline that is the scorer;
in the server it is the scheduler thread (dream2reward.serving.scheduler), the only thread
that reads or writes a session's state once its first frame is submitted.

Ring buffer: the last (H - 1)·s + h + 1 grid latents, H + h at the paper's history stride
s = 1 (enough for every future context and start latent; padding with step 0 only happens
while step 0 is still in the ring).
Predictive precompute: when step s is filled, the context of target s + h is complete, so
its prediction can be computed before frame s + h arrives (`ahead_targets`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dream2reward.model import context as ctx
from dream2reward.model.config import ModelConfig
from dream2reward.model.grid import GridClock, Placement, gap_fill


@dataclass(frozen=True, eq=False)
class Context:
    """What predicting target step `target` needs: its H context latents and the goal."""

    target: int
    history: torch.Tensor  # (H, C, h, w)
    goal: torch.Tensor  # (D_g,)


@dataclass(frozen=True, eq=False)
class Transition:
    """The observed transition ending at grid step `step`: z_t and z_{t-h}, and what a
    progress head reads at that step: the H_p newest latents (oldest first) and the goal."""

    step: int
    z_t: torch.Tensor  # (C, h, w)
    z_start: torch.Tensor  # (C, h, w)
    recent: torch.Tensor  # (H_p, C, h, w); H_p = 0 without a progress head
    goal: torch.Tensor  # (D_g,)


class EpisodeState:
    def __init__(
        self,
        cfg: ModelConfig,
        goal: torch.Tensor,
        max_gap: int | None = None,
        origin: float | None = None,
        *,
        progress_history: int,  # H_p of the engine's progress head (0: none); required, so no
        # caller forgets it (a head would then read no latents)
    ):
        self.cfg = cfg
        self.goal = goal  # (D_g,)
        self.clock = GridClock(cfg.fps, max_gap, origin)  # max_gap, origin: see GridClock
        # offsets of the latents a progress head reads at step t: t-H_p+1 .. t (padded with z_0)
        self.recent_offsets = ctx.context_offsets(0, progress_history)
        # the ring keeps the field's span; a loaded head reads no further back (loading refuses
        # H_p > span, at the checkpoint's horizon and at an overridden one), so its latents
        # are always still in the ring
        self.keep = ctx.context_span(cfg.history, cfg.history_stride, cfg.horizon)
        if progress_history > self.keep:
            raise ValueError(f"progress history {progress_history} > ring span {self.keep}")
        # (H,) offsets of a target's context latents from the target (one κ = h for a stream)
        self.context_offsets = ctx.context_offsets(cfg.horizon, cfg.history, cfg.history_stride)
        self.latents: dict[int, torch.Tensor] = {}  # grid step -> (C, h, w)
        self.predictions: dict[int, torch.Tensor] = {}  # target step -> x_1 (C, h, w)
        self.last_step = -1

    def place(self, timestamp: float) -> Placement:
        return self.clock.place(timestamp)

    def push(self, placement: Placement, latent: torch.Tensor) -> list[int]:
        """Add an on-grid frame's latent (and interpolated gap steps); returns the new steps.
        The gap latents are computed before anything is stored."""
        k = placement.step
        assert k is not None and k > self.last_step
        fill = []
        if placement.gap and self.last_step >= 0:
            fill = gap_fill(self.last_step, self.latents[self.last_step], k, latent)
        new = []
        for g, z in fill:
            self.latents[g] = z
            new.append(g)
        self.latents[k] = latent
        new.append(k)
        self.last_step = k
        for s in [s for s in self.latents if s <= k - self.keep]:
            del self.latents[s]
        for s in [s for s in self.predictions if s < k]:
            del self.predictions[s]
        return new

    def keep_prediction(self, target: int, x1: torch.Tensor) -> None:
        """Keep a precomputed x_1 until its frame arrives (dropped if that step has passed)."""
        if target > self.last_step:
            self.predictions[target] = x1

    def history(self, target: int) -> torch.Tensor:
        """(H, C, h, w) context latents for `target` at the deployment horizon."""
        return torch.stack([self.latents[i] for i in self.context_steps(target)])

    def context_steps(self, target: int) -> list[int]:
        """Grid steps of the context of `target` (model.context, at the model's stride)."""
        return ctx.context_indices(target, self.context_offsets).tolist()

    def context(self, target: int) -> Context:
        return Context(target, self.history(target), self.goal)

    def recent_steps(self, step: int) -> list[int]:
        """Grid steps a progress head reads at `step`: the H_p newest, padded with step 0."""
        return ctx.context_indices(step, self.recent_offsets).tolist()

    def transition(self, step: int) -> Transition:
        recent = [self.latents[i] for i in self.recent_steps(step)]
        z_t = self.latents[step]
        return Transition(
            step,
            z_t,
            self.latents[step - self.cfg.horizon],
            torch.stack(recent) if recent else z_t.new_empty(0, *z_t.shape),
            self.goal,
        )

    def ahead_targets(self, new_steps: list[int]) -> list[int]:
        """Predictive precompute: targets s + h of newly filled steps that lie ahead of the
        newest step, are not predicted yet and whose context is now complete."""
        h = self.cfg.horizon
        return [
            s + h
            for s in new_steps
            if s + h > self.last_step and s + h not in self.predictions and self.has_context(s + h)
        ]

    def needs_prediction(self, step: int) -> bool:
        """The transition ending at `step` is scorable but its prediction is not there yet (the
        first steps of an episode, precompute off, or a session rebuilt by replay)."""
        return self.scorable(step) and step not in self.predictions and self.has_context(step)

    def has_context(self, target: int) -> bool:
        """False only in a session rebuilt by replay, for targets reaching before the replay."""
        return all(i in self.latents for i in self.context_steps(target))

    def scorable(self, step: int) -> bool:
        return (
            step >= self.cfg.horizon
            and step - self.cfg.horizon in self.latents
            and all(i in self.latents for i in self.recent_steps(step))
        )
