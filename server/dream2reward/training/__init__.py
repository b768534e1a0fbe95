"""Training: latent cache, transition sampler, the `d2r train` loop and its resumable state."""

from dream2reward.training.trainer import TrainConfig, train

__all__ = ["TrainConfig", "train"]
