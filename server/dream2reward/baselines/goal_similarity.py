"""Goal similarity in the style of LIV / VIP: the reward is the cosine between the current
latent and the task's goal latent, the mean final-frame latent of its demonstrations
(normalised space, flattened). It can only score tasks seen in its training data."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from dream2reward.baselines.common import BaselineScorer
from dream2reward.foundations.errors import InputError


class GoalSimilarity(BaselineScorer):
    kind = "goal"

    def __init__(self, meta: dict, tensors: dict[str, torch.Tensor], path: Path | None = None):
        super().__init__(meta, tensors, path)
        self.tasks: list[str] = list(meta["tasks"])
        self.goals = tensors["goals"]  # (num_tasks, C, h, w)

    @torch.no_grad()
    def grid_scores(self, latents: torch.Tensor, task: str) -> np.ndarray:
        if task not in self.tasks:
            raise InputError(
                f"the goal-similarity baseline has no goal latent for task "
                f"{task!r}; it scores only the {len(self.tasks)} tasks it saw"
            )
        g = self.goals[self.tasks.index(task)].reshape(1, -1).double()
        z = latents.reshape(len(latents), -1).double()
        return torch.nn.functional.cosine_similarity(z, g, dim=1).numpy()
