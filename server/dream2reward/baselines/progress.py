"""Progress regression in the style of ROBOMETER / ReWiND: predict normalised time t/T of a
successful demonstration from the current latent, its H-1 predecessors and the goal.

Rewind augmentation: with probability `rewind_p` a training sequence runs forward to a split
point k, then backwards for L ≤ k steps, labelled with the (decreasing) progress of the
frames it revisits, so the regressor learns that undoing progress lowers the reward.
The native reward is the predicted progress p_t ∈ [0, 1].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dream2reward.baselines.common import BaselineScorer
from dream2reward.model.progress_head import ProgressNet


class ProgressRegression(BaselineScorer):
    kind = "progress"

    def __init__(self, meta: dict, tensors: dict[str, torch.Tensor], path: Path | None = None):
        super().__init__(meta, tensors, path)
        self.history = int(meta["history"])
        self.net = ProgressNet(
            tuple(meta["latent_shape"]), self.history, self.language.dim, **meta.get("net", {})
        )
        self.net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
        self.net.eval()

    @torch.no_grad()
    def grid_scores(self, latents: torch.Tensor, task: str) -> np.ndarray:
        k = len(latents)
        idx = np.maximum(np.arange(k)[:, None] + np.arange(-self.history + 1, 1)[None], 0)
        goal = self.language.embed_one(task)
        logits = self.net(latents[torch.from_numpy(idx)], goal.expand(k, -1))
        return torch.sigmoid(logits).double().numpy()


def rewind_batch(
    lengths: np.ndarray,
    starts: np.ndarray,
    history: int,
    n: int,
    rewind_p: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(n, H) flat latent indices, (n,) episode ids, (n,) progress labels."""
    probs = lengths / lengths.sum()
    idx, eps, labels = np.empty((n, history), np.int64), np.empty(n, np.int64), np.empty(n)
    for i in range(n):
        e = rng.choice(len(lengths), p=probs)
        t_len = int(lengths[e])
        if t_len >= 3 and rng.random() < rewind_p:
            k = int(rng.integers(1, t_len))
            back = int(rng.integers(1, k + 1))
            seq = np.concatenate([np.arange(k + 1), np.arange(k - 1, k - back - 1, -1)])
        else:
            seq = np.arange(t_len)
        pos = int(rng.integers(len(seq)))
        hist = seq[np.maximum(np.arange(pos - history + 1, pos + 1), 0)]
        idx[i], eps[i] = starts[e] + hist, e
        labels[i] = seq[pos] / max(1, t_len - 1)
    return idx, eps, labels
