"""Per-task reward normalisation statistics (μ, σ), estimated once and then held fixed.

`normalized = (raw - μ_task) / σ_task` (Eq. rl_reward). A task text without its own entry
uses the pooled statistics over every calibrated task (key POOLED). An uncalibrated model
returns NaN for `normalized`, never a made-up number; `raw` is always available.

calibration.json is {"format": 2, "measured": {...}, "stats": {task: {"mu", "sigma"}}}:
"measured" is what decided the raw reward the statistics were estimated on
(model.reward_identity, which drops a stale calibration at load). A file of the first format
is the bare stats mapping and records nothing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dream2reward.foundations.errors import CheckpointError

POOLED = "*"
FORMAT = 2  # 2: records what the raw reward it was estimated on was made of


@dataclass(frozen=True)
class Calibration:
    # task text -> (μ, σ) of the raw reward; POOLED holds the statistics over all tasks.
    stats: dict[str, tuple[float, float]] = field(default_factory=dict)
    # what decided the raw reward it was estimated on (reward_identity.measured; None: a file
    # of the first format, which records nothing)
    measured: dict | None = None

    def lookup(self, task: str) -> tuple[float, float] | None:
        return self.stats.get(task) or self.stats.get(POOLED)

    def pooled_for(self, task: str) -> bool:
        """Whether `task` has no statistics of its own and falls back to the pooled ones."""
        return task not in self.stats and POOLED in self.stats

    def apply(self, task: str, raw: np.ndarray) -> np.ndarray:
        ms = self.lookup(task)
        raw = np.asarray(raw, dtype=np.float64)
        if ms is None:
            return np.full_like(raw, np.nan)
        return (raw - ms[0]) / ms[1]

    @classmethod
    def estimate(cls, raw_by_task: dict[str, list[np.ndarray]], *, measured: dict) -> Calibration:
        """μ, σ per task from valid raw rewards of the checkpoint `measured` describes
        (reward_identity.measured); σ floored at 1e-6."""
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
        return cls(stats, measured)

    def save(self, path: str | Path) -> None:
        stats = {k: {"mu": m, "sigma": s} for k, (m, s) in sorted(self.stats.items())}
        doc = stats
        if self.measured is not None:
            doc = {"format": FORMAT, "measured": self.measured, "stats": stats}
        Path(path).write_text(json.dumps(doc, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> Calibration:
        p = Path(path)
        if not p.is_file():
            return cls()
        try:
            d = json.loads(p.read_text())
            # the first format is the bare mapping: a task called "format" there holds a dict
            measured, fmt = None, d.get("format")
            if isinstance(fmt, int):
                if fmt > FORMAT:
                    raise CheckpointError(
                        f"{p}: calibration format {fmt} is newer than this dream2reward "
                        f"({FORMAT}); upgrade dream2reward, or run d2r calibrate again"
                    )
                measured, d = d["measured"], d["stats"]
                if not isinstance(measured, dict):
                    raise TypeError(f"'measured' is {type(measured).__name__}, not a mapping")
            return cls({k: (float(v["mu"]), float(v["sigma"])) for k, v in d.items()}, measured)
        except CheckpointError:
            raise
        except Exception as e:
            raise CheckpointError(
                f"{p}: unreadable calibration ({type(e).__name__}: {e}); run d2r calibrate "
                "again, or delete it for an uncalibrated model"
            ) from None
