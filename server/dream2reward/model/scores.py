"""Per-step scores of one episode, aligned with its input frames."""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from dream2reward.foundations import strict_json

FIELDS = ("raw", "angular", "magnitude", "log_ratio", "normalized", "progress", "familiarity")


@dataclass
class EpisodeScores:
    """One entry per input frame. `valid[i]` is False for frames with no reward: the first h
    grid steps (no transition yet) and frames off the model's grid; their values are NaN."""

    task: str
    timestamps: np.ndarray  # (T,) seconds
    grid_step: np.ndarray  # (T,) int, -1 for off-grid frames
    valid: np.ndarray  # (T,) bool
    raw: np.ndarray  # (T,) float64
    angular: np.ndarray
    magnitude: np.ndarray
    log_ratio: np.ndarray
    normalized: np.ndarray
    # p_t of the model's progress head (NaN without one); raw includes progress_weight · p_t
    progress: np.ndarray
    # φ_t ∈ [0, 1] of the scored frame (model.familiarity; NaN where the model has none)
    familiarity: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)

    @classmethod
    def native(
        cls,
        task: str,
        timestamps: np.ndarray,
        grid_step: np.ndarray,
        valid: np.ndarray,
        raw: np.ndarray,
    ) -> EpisodeScores:
        """Scores of a method with only a native reward (baselines, controls): the alignment
        components do not exist and stay NaN."""
        nan = np.full(len(raw), np.nan)
        return cls(task, timestamps, grid_step, valid, raw, *(nan.copy() for _ in range(6)))

    @property
    def episode_familiarity(self) -> float:
        """The episode's familiarity over valid steps (model.familiarity.episode_familiarity:
        the 90th percentile of φ_t; NaN without one)."""
        from dream2reward.model.familiarity import episode_familiarity

        return episode_familiarity(self.familiarity[self.valid])

    @property
    def mean_raw(self) -> float:
        """Episode-mean raw reward over valid steps (the failure-detection score)."""
        return float(np.mean(self.raw[self.valid])) if self.valid.any() else float("nan")

    def rows(self) -> list[dict]:
        return [
            {
                "frame": i,
                "timestamp": float(self.timestamps[i]),
                "grid_step": int(self.grid_step[i]),
                "valid": bool(self.valid[i]),
                **{f: float(getattr(self, f)[i]) for f in FIELDS},
            }
            for i in range(len(self))
        ]

    def save(self, path: str | Path, extra: dict[str, np.ndarray] | None = None) -> Path:
        """Write .csv or .json (by suffix), or .npz with one array per field (and `extra`)."""
        path = Path(path)
        if path.suffix == ".csv":
            with path.open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(self.rows()[0]) if len(self) else ["frame"])
                w.writeheader()
                w.writerows(self.rows())
        elif path.suffix == ".json":
            path.write_text(strict_json.dumps({"task": self.task, "steps": self.rows()}, indent=1))
        elif path.suffix == ".npz":
            np.savez(
                path,
                timestamps=self.timestamps,
                grid_step=self.grid_step,
                valid=self.valid,
                **{f: getattr(self, f) for f in FIELDS},
                **(extra or {}),
            )
        else:
            raise ValueError(f"unsupported output {path.suffix!r}; use .csv, .json or .npz")
        return path
