"""Per-task reward normalisation statistics (μ, σ), estimated once and then held fixed.

`normalized = (raw - μ_task) / σ_task` (Eq. rl_reward). A task text without its own entry
uses the pooled statistics over every calibrated task (key POOLED). An uncalibrated model
returns NaN for `normalized`, never a made-up number; `raw` is always available.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

POOLED = "*"


@dataclass(frozen=True)
class Calibration:
    # task text -> (μ, σ) of the raw reward; POOLED holds the statistics over all tasks.
    stats: dict[str, tuple[float, float]] = field(default_factory=dict)

    def lookup(self, task: str) -> tuple[float, float] | None:
        return self.stats.get(task) or self.stats.get(POOLED)

    def apply(self, task: str, raw: np.ndarray) -> np.ndarray:
        ms = self.lookup(task)
        raw = np.asarray(raw, dtype=np.float64)
        if ms is None:
            return np.full_like(raw, np.nan)
        return (raw - ms[0]) / ms[1]

    @classmethod
    def estimate(cls, raw_by_task: dict[str, list[np.ndarray]]) -> Calibration:
        """μ, σ per task from valid raw rewards; σ floored at 1e-6."""
        stats: dict[str, tuple[float, float]] = {}
        pooled = []
        for task, streams in raw_by_task.items():
            x = np.concatenate([s[np.isfinite(s)] for s in streams]) if streams else np.array([])
            if len(x) == 0:
                continue
            stats[task] = (float(x.mean()), max(float(x.std()), 1e-6))
            pooled.append(x)
        if pooled:
            x = np.concatenate(pooled)
            stats[POOLED] = (float(x.mean()), max(float(x.std()), 1e-6))
        return cls(stats)

    def save(self, path: str | Path) -> None:
        Path(path).write_text(
            json.dumps(
                {k: {"mu": m, "sigma": s} for k, (m, s) in sorted(self.stats.items())}, indent=1
            )
        )

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        p = Path(path)
        if not p.is_file():
            return cls()
        d = json.loads(p.read_text())
        return cls({k: (float(v["mu"]), float(v["sigma"])) for k, v in d.items()})
