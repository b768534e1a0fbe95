"""The temporal grid: placing frames with timestamps onto the model's fixed frame rate.

Rule (causal: decided when a frame arrives, never by looking ahead). Grid step k sits at
t_0 + k / fps, where t_0 is the episode's first timestamp. A frame with timestamp t claims
step k = the nearest grid step to t (ties go to the earlier step):

- k greater than the last claimed step: the frame becomes step k (it is *on the grid*);
- otherwise (a faster stream than the grid): the frame is *off the grid*; it gets no reward
  of its own (`valid=False`) and does not change the episode state;
- when k jumps by more than one (a slower stream, or dropped frames), the skipped steps are
  filled by linear interpolation in latent space between the previous on-grid latent and
  this frame's latent, so a 10 Hz stream on a 20 fps grid still sees motion of the right size.

Offline scoring and the streaming server use this same class, so both place frames alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dream2reward.errors import InputError


@dataclass(frozen=True)
class Placement:
    """Where a frame landed. `step` is None for an off-grid frame; `gap` counts the steps
    between the previous on-grid step and `step` that are filled by interpolation."""

    step: int | None
    gap: int = 0


class GridClock:
    def __init__(self, fps: float):
        self.fps = float(fps)
        self.t0: float | None = None
        self.last_step = -1
        self.last_time = float("-inf")

    def place(self, timestamp: float) -> Placement:
        t = float(timestamp)
        if t != t:  # NaN
            raise InputError("timestamp is NaN; send seconds since any fixed origin")
        if t <= self.last_time:
            raise InputError(
                f"timestamp {t:.6f}s is not after the previous frame's {self.last_time:.6f}s; "
                "timestamps must increase strictly"
            )
        self.last_time = t
        if self.t0 is None:
            self.t0 = t
        k = math.ceil((t - self.t0) * self.fps - 0.5 - 1e-9)  # nearest step, ties go earlier
        if k <= self.last_step:
            return Placement(step=None)
        gap = k - self.last_step - 1 if self.last_step >= 0 else 0
        self.last_step = k
        return Placement(step=k, gap=gap)


def gap_fill(prev_step: int, prev_latent, step: int, latent) -> list[tuple[int, object]]:
    """Latents for the steps strictly between two on-grid steps, linear in time."""
    return [
        (
            g,
            (1 - (g - prev_step) / (step - prev_step)) * prev_latent
            + ((g - prev_step) / (step - prev_step)) * latent,
        )
        for g in range(prev_step + 1, step)
    ]
