"""Baselines trained on the same positives with the same frozen encoders, scored by the same
evaluation code: progress regression (ROBOMETER / ReWiND style) and goal similarity
(LIV / VIP style). `load_scorer(path)` opens a Dream2Reward model or any baseline."""

from __future__ import annotations

from pathlib import Path

from dream2reward.baselines.common import BASELINE_FILE, FILES, BaselineScorer


def load_scorer(path: str | Path | None):
    """A checkpoint directory -> an object with `score_episodes` and `name`."""
    from dream2reward.model.reward_model import RewardModel

    if path is not None and (Path(path) / BASELINE_FILE).is_file():
        return BaselineScorer.load(path)
    return RewardModel.load(path)


def scorer_digest(path: str | Path) -> str:
    """A checkpoint directory's identity (`model.checkpoint.digest`), either kind: for a
    Dream2Reward model the digest its ModelInfo.model_version ends with."""
    from dream2reward.model.checkpoint import digest

    if (Path(path) / BASELINE_FILE).is_file():
        return digest(path, FILES)
    return digest(path)


__all__ = ["BASELINE_FILE", "BaselineScorer", "load_scorer", "scorer_digest"]
