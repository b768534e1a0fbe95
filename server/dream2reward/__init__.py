"""Dream2Reward: rewards from latent transition alignment.

`from dream2reward import RewardModel` is the offline entry point; the gRPC server in
`dream2reward.serving` wraps the same engine.
"""

__version__ = "0.1.0"

from dream2reward.model import EpisodeInput, EpisodeScores, RewardModel

__all__ = ["EpisodeInput", "EpisodeScores", "RewardModel", "__version__"]
