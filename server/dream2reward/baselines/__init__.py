"""Baselines trained on the same positives with the same frozen encoders, scored by the same
evaluation code: progress regression (ROBOMETER / ReWiND style) and goal similarity
(LIV / VIP style). `load_scorer(path)` opens a Dream2Reward model or any baseline."""

from __future__ import annotations

from pathlib import Path

from dream2reward.baselines.common import BASELINE_FILE, FILES, BaselineScorer


def is_baseline(path: str | Path | None) -> bool:
    """Whether a checkpoint directory holds a baseline (else a Dream2Reward model)."""
    return path is not None and (Path(path) / BASELINE_FILE).is_file()


def load_scorer(path: str | Path | None, threads: int = 1, inference: dict | None = None):
    """A checkpoint directory -> an object with `score_episodes` and `name`: a baseline, or a
    Dream2Reward model (None: the embedded default) loaded with `threads` and the `inference`
    overrides (InputError for a baseline, which has no inference settings)."""
    from dream2reward.model.reward_model import RewardModel

    if not is_baseline(path):
        return RewardModel.load(path, threads=threads, inference=inference)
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
