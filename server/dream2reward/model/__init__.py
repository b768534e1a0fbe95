"""The Dream2Reward model: conditioning, velocity field, rectified flow, alignment reward."""

from dream2reward.model.config import FieldConfig, ModelConfig
from dream2reward.model.reward import Readout, RewardParams, alignment_reward
from dream2reward.model.reward_model import EpisodeInput, RewardModel
from dream2reward.model.scores import EpisodeScores

__all__ = [
    "EpisodeInput",
    "EpisodeScores",
    "FieldConfig",
    "ModelConfig",
    "Readout",
    "RewardModel",
    "RewardParams",
    "alignment_reward",
]
