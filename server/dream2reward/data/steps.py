"""An episode's control record, for offline RL: T env steps between T + 1 observations.

Frames (what the reward model sees) and steps (what a policy sees and does) keep separate
clocks on the same time axis: a camera usually records fewer frames than the env takes steps
(Meta-World: one grid frame every 3 steps). Step t goes from observation t, at `timestamps[t]`,
to observation t + 1, at `timestamps[t + 1]`; the reward of step t is that of the transition
ending at observation t + 1 (`dream2reward.offline.step_rewards`).

Stored in the episode's .npz beside `frames` as `step_<field>` arrays.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np

from dream2reward.foundations.errors import DataError

PREFIX = "step_"


@dataclass(frozen=True)
class Steps:
    """observations (T+1, ...) float; actions (T, ...) float; timestamps (T+1,) seconds,
    strictly increasing, on the frames' clock; terminations, truncations (T,) bool (Gymnasium's
    meaning); rewards (T,) the env's own reward and success (T,) its success flag after each
    step, when recorded."""

    observations: np.ndarray
    actions: np.ndarray
    timestamps: np.ndarray
    terminations: np.ndarray
    truncations: np.ndarray
    rewards: np.ndarray | None = None
    success: np.ndarray | None = None

    def __post_init__(self) -> None:
        t = len(self.actions)
        want = {
            "observations": t + 1,
            "timestamps": t + 1,
            "terminations": t,
            "truncations": t,
            "rewards": t,
            "success": t,
        }
        for name, n in want.items():
            a = getattr(self, name)
            if a is not None and len(a) != n:
                raise ValueError(f"steps: {t} actions need {name} of length {n}, got {len(a)}")
        if t == 0:
            raise ValueError("steps: an episode needs at least one step")
        if not np.all(np.diff(self.timestamps) > 0):
            raise ValueError("steps: timestamps must be strictly increasing")

    def __len__(self) -> int:
        return len(self.actions)

    def arrays(self) -> dict[str, np.ndarray]:
        """The npz arrays (`step_<field>`), absent optional fields left out."""
        out = {}
        for f in fields(self):
            a = getattr(self, f.name)
            if a is not None:
                out[PREFIX + f.name] = np.asarray(a)
        return out

    @classmethod
    def from_arrays(cls, arrays, path: str | Path = "") -> Steps | None:
        """The Steps stored in a loaded npz, or None when it has none."""
        names = [f.name for f in fields(cls)]
        present = {n: arrays[PREFIX + n] for n in names if PREFIX + n in arrays}
        if not present:
            return None
        missing = [n for n in names[:5] if n not in present]
        if missing:
            raise DataError(
                path, f"step arrays incomplete: missing {[PREFIX + n for n in missing]}"
            )
        try:
            return cls(**present)
        except ValueError as e:
            raise DataError(path, str(e)) from None
