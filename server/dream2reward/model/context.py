"""The non-trainable conditioning construction C (Eq. flow_context_target).

For the transition ending at grid step t with offset κ, the context holds H latents ending at
the transition start, z_{t-κ-(H-1)s}, ..., z_{t-κ-s}, z_{t-κ}, the goal embedding g and the
offset code κ. The history stride s is 1 in the paper (H consecutive frames of its 4 fps grid,
750 ms); a model on a faster grid can space its history out to span a similar time. Steps
before the episode start (index < 0) are padded with the first frame's latent z_0: the episode
is treated as having rested in its first observed state, which is what a robot at reset looks
like.
"""

from __future__ import annotations

import numpy as np


def context_offsets(kappa: np.ndarray | int, history: int, stride: int = 1) -> np.ndarray:
    """Offsets of the H context latents from their endpoint t: -κ-(H-1)s, ..., -κ-s, -κ.
    Scalar κ -> (H,); (N,) κ -> (N, H). A stream computes its (H,) once (one κ = h)."""
    return np.arange((1 - history) * stride, 1, stride) - np.asarray(kappa)[..., None]


def context_indices(ts: np.ndarray | int, offsets: np.ndarray) -> np.ndarray:
    """Grid indices t + offsets, padded with step 0 (z_0) before the episode start."""
    return np.maximum(np.asarray(ts)[..., None] + offsets, 0)


def context_index_matrix(
    ts: np.ndarray | int, kappa: np.ndarray | int, history: int, stride: int = 1
) -> np.ndarray:
    """Context indices for endpoints t and offsets κ: (N,), (N,) -> (N, H); scalars -> (H,)."""
    return context_indices(ts, context_offsets(kappa, history, stride))


def context_span(history: int, stride: int, horizon: int) -> int:
    """Grid steps a stream keeps to score every later transition at `horizon`: (H-1)s + h
    reach back from the next target to its oldest context latent z_{t-h-(H-1)s}, plus one
    spare step, so that the paper's s = 1 keeps exactly H + h."""
    return (history - 1) * stride + horizon + 1
