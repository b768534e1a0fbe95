"""The non-trainable conditioning construction C (Eq. flow_context_target).

For the transition ending at grid step t with offset κ, the context holds the H latents
z_{t-κ-H+1 .. t-κ}, the goal embedding g and the offset code κ. Steps before the episode
start (index < 0) are padded with the first frame's latent z_0: the episode is treated as
having rested in its first observed state, which is what a robot at reset looks like.
"""

from __future__ import annotations

import numpy as np


def context_steps(t: int, kappa: int, history: int) -> np.ndarray:
    """Grid indices of the H context latents for endpoint t and offset κ (padded with 0)."""
    start = t - kappa
    return np.maximum(np.arange(start - history + 1, start + 1), 0)


def context_index_matrix(ts: np.ndarray, kappa: np.ndarray, history: int) -> np.ndarray:
    """Vectorised context_steps: (N,), (N,) -> (N, H) int indices."""
    start = np.asarray(ts) - np.asarray(kappa)
    return np.maximum(start[:, None] + np.arange(-history + 1, 1)[None], 0)
