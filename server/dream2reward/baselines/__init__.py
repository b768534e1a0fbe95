"""Baselines trained on the same positives with the same frozen encoders, scored by the same
evaluation code: progress regression (ROBOMETER / ReWiND style) and goal similarity
(LIV / VIP style). `load_scorer(path)` opens a Dream2Reward model or any baseline."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from dream2reward.baselines.common import BASELINE_FILE, BaselineScorer


def __getattr__(name: str):
    # torch loads on first use, not on `import dream2reward.baselines` (`d2r --help` is quick)
    if name in ("BASELINE_FILE", "BaselineScorer"):
        from dream2reward.baselines import common

        return getattr(common, name)
    raise AttributeError(f"module 'dream2reward.baselines' has no attribute {name!r}")


def is_baseline(path: str | Path | None) -> bool:
    """Whether a checkpoint directory holds a baseline (else a Dream2Reward model)."""
    from dream2reward.baselines.common import BASELINE_FILE

    return path is not None and (Path(path) / BASELINE_FILE).is_file()


def load_scorer(path: str | Path | None, threads: int = 1, inference: dict | None = None):
    """A checkpoint directory -> an object with `score_episodes` and `name`: a baseline, or a
    Dream2Reward model (None: the embedded default) loaded with `threads` and the `inference`
    overrides (InputError for a baseline, which has no inference settings)."""
    from dream2reward.model.reward_model import RewardModel

    if not is_baseline(path):
        return RewardModel.load(path, threads=threads, inference=inference)
    from dream2reward.baselines.common import BaselineScorer

    refuse_inference(path, inference)
    return BaselineScorer.load(path)


def refuse_inference(path: str | Path, inference: dict | None) -> None:
    """InputError if inference overrides are given for the baseline at `path` (it has none)."""
    from dream2reward.foundations.errors import InputError

    if inference:
        raise InputError(
            f"{path} is a baseline: it has no inference settings to --set "
            f"({', '.join(sorted(inference))}); pass --set with a Dream2Reward model only"
        )


def scorer_digest(path: str | Path) -> str:
    """A checkpoint directory's identity (`model.checkpoint.digest`), either kind: for a
    Dream2Reward model the digest its ModelInfo.model_version ends with."""
    from dream2reward.baselines.common import FILES
    from dream2reward.model.checkpoint import digest

    return digest(path, FILES) if is_baseline(path) else digest(path)


__all__ = [
    "BASELINE_FILE",
    "BaselineScorer",
    "is_baseline",
    "load_scorer",
    "refuse_inference",
    "scorer_digest",
]
