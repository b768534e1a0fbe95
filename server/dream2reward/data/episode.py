"""One recorded episode: uint8 RGB frames, their timestamps, the goal text and an optional label."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dream2reward.data.steps import Steps
from dream2reward.foundations.errors import InputError


@dataclass(frozen=True)
class Episode:
    """An episode in memory.

    frames: (T, H, W, 3) uint8 RGB. timestamps: (T,) float64 seconds, strictly increasing.
    success: True/False when labelled, None for unlabelled demonstrations.
    steps: the env steps (observations, actions) when recorded, for offline RL.
    """

    id: str
    task: str
    frames: np.ndarray
    timestamps: np.ndarray
    success: bool | None = None
    source: str = ""
    steps: Steps | None = None

    def __post_init__(self) -> None:
        check_frames(self.frames, what=f"episode {self.id!r}")
        ts = np.asarray(self.timestamps, dtype=np.float64)
        if ts.shape != (len(self.frames),):
            raise InputError(
                f"episode {self.id!r}: {len(self.frames)} frames but timestamps of shape "
                f"{ts.shape}; give one timestamp per frame"
            )
        object.__setattr__(self, "timestamps", ts)

    def __len__(self) -> int:
        return len(self.frames)


def check_frames(frames: np.ndarray, what: str = "frames") -> None:
    """Raise InputError unless `frames` is a non-empty (T, H, W, 3) uint8 array."""
    if not isinstance(frames, np.ndarray):
        raise InputError(f"{what}: expected a numpy array, got {type(frames).__name__}")
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise InputError(f"{what}: expected shape (T, H, W, 3) with T >= 1, got {frames.shape}")
    if frames.dtype != np.uint8:
        raise InputError(f"{what}: expected dtype uint8 RGB, got {frames.dtype}; scale to 0..255")


def uniform_timestamps(n: int, fps: float) -> np.ndarray:
    """Timestamps (seconds) of `n` frames recorded at a constant `fps`, starting at 0."""
    if not fps > 0:
        raise InputError(f"fps must be positive, got {fps}")
    return np.arange(n, dtype=np.float64) / float(fps)
