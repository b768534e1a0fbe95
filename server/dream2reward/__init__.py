"""Dream2Reward: rewards from latent transition alignment.

`from dream2reward import RewardModel` is the offline entry point; the gRPC server in
`dream2reward.serving` wraps the same engine. The model (and torch) loads on first use of
these names, so `d2r --help` and `d2r --version` answer at once.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"

__all__ = ["EpisodeInput", "EpisodeScores", "RewardModel", "__version__"]

if TYPE_CHECKING:
    from dream2reward.model import EpisodeInput, EpisodeScores, RewardModel


def __getattr__(name: str):
    if name in ("EpisodeInput", "EpisodeScores", "RewardModel"):
        from dream2reward import model

        return getattr(model, name)
    raise AttributeError(f"module 'dream2reward' has no attribute {name!r}")
