"""The temporal grid: placing frames with timestamps onto the model's fixed frame rate.

Rule (causal: decided when a frame arrives, never by looking ahead). Grid step k sits at
t_0 + k / fps, where t_0 is the episode's first timestamp. A frame with timestamp t claims
step k = the nearest grid step to t (ties go to the earlier step):

- k greater than the last claimed step: the frame becomes step k (it is *on the grid*);
- otherwise (a faster stream than the grid): the frame is *off the grid*; it gets no reward
  of its own (`valid=False`) and does not change the episode state;
- when k jumps by more than one (a slower stream, or dropped frames), the skipped steps are
  filled by linear interpolation in latent space between the previous on-grid latent and
  this frame's latent, so a 10 Hz stream on a 20 fps grid still sees motion of the right size;
  a clock with `max_gap` refuses a frame that would skip more steps than that (GridGapError).

A frame that fails to place (NaN, not increasing, too large a gap) changes nothing: the clock
only moves on `commit`, after every check.

Offline scoring and the streaming server use this same class, so both place frames alike.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from dream2reward.foundations.errors import InputError


class TimestampOrderError(InputError):
    """A timestamp not after the previous frame's."""


class TimestampRangeError(InputError):
    """A timestamp that is not finite, or too far from the episode origin to place."""


class GridGapError(InputError):
    """A frame that jumps more grid steps ahead than the clock's `max_gap` allows."""

    def __init__(self, message: str, gap: int, limit: int):
        self.gap, self.limit = gap, limit
        super().__init__(message)


@dataclass(frozen=True)
class Placement:
    """Where a frame landed. `step` is None for an off-grid frame; `gap` counts the steps
    between the previous on-grid step and `step` that are filled by interpolation.
    `timestamp` and `origin` are what `GridClock.commit` records."""

    step: int | None
    gap: int = 0
    timestamp: float = float("nan")
    origin: float = float("nan")


@dataclass(frozen=True)
class GridPosition:
    """Where an episode stands on its grid: the last claimed step and the origin t_0 (None
    before the first frame, unless given)."""

    last_step: int = -1
    origin: float | None = None


class GridClock:
    """The grid state of one episode. `peek` places a frame without changing anything (it is
    the step that can fail); `commit` records a placement; `place` does both.

    `max_gap`: the most grid steps one frame may skip (each is filled with an interpolated
    latent, so this bounds the work and memory one frame can cause); None: no limit.
    `origin`: t_0 when it is known before the first frame (a resumed stream)."""

    def __init__(self, fps: float, max_gap: int | None = None, origin: float | None = None):
        self.fps = float(fps)
        self.max_gap = max_gap
        self.t0: float | None = origin
        self.last_step = -1
        self.last_time = float("-inf")

    @property
    def position(self) -> GridPosition:
        return GridPosition(self.last_step, self.t0)

    def copy(self) -> GridClock:
        c = GridClock(self.fps, self.max_gap)
        c.t0, c.last_step, c.last_time = self.t0, self.last_step, self.last_time
        return c

    def peek(self, timestamp: float) -> Placement:
        t = float(timestamp)
        if t != t:  # NaN
            raise TimestampRangeError("timestamp is NaN; send seconds since any fixed origin")
        if not math.isfinite(t):
            raise TimestampRangeError(f"timestamp is {t}; send finite seconds")
        if t <= self.last_time:
            raise TimestampOrderError(
                f"timestamp {t:.6f}s is not after the previous frame's {self.last_time:.6f}s; "
                "timestamps must increase strictly"
            )
        t0 = t if self.t0 is None else self.t0
        x = (t - t0) * self.fps
        if not math.isfinite(x):
            raise TimestampRangeError(
                f"timestamp {t:g}s is too far from the episode origin {t0:g}s to place on the grid"
            )
        k = math.ceil(x - 0.5 - 1e-9)  # nearest step, ties go earlier
        if k <= self.last_step:
            return Placement(None, 0, t, t0)
        gap = k - self.last_step - 1 if self.last_step >= 0 else 0
        if self.max_gap is not None and gap > self.max_gap:
            raise GridGapError(
                f"timestamp {t:.6g}s skips {gap} grid steps ({gap / self.fps:.6g}s) after the "
                f"previous frame; at most {self.max_gap} are filled by interpolation",
                gap,
                self.max_gap,
            )
        return Placement(k, gap, t, t0)

    def commit(self, p: Placement) -> None:
        """Record a placement `peek` returned (on this clock or a copy of it)."""
        self.last_time = p.timestamp
        if self.t0 is None:
            self.t0 = p.origin
        if p.step is not None:
            self.last_step = p.step

    def place(self, timestamp: float) -> Placement:
        p = self.peek(timestamp)
        self.commit(p)
        return p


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
