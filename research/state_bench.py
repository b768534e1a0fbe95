"""Per-frame EpisodeState work alone (no model): place, push, precompute targets, context,
transition. Prints the best of N rounds, in microseconds a frame. To time another commit's code,
from the repository root:

    git worktree add /tmp/old-1f43968 1f43968
    PYTHONPATH=/tmp/old-1f43968/server .venv/bin/python -m research.state_bench 15
"""

import sys
import time

import torch

from dream2reward.model.config import ModelConfig
from dream2reward.model.episode_state import EpisodeState

FRAMES, EPISODES = 300, 10


def episode(cfg: ModelConfig, latents: list[torch.Tensor], goal: torch.Tensor) -> None:
    st = EpisodeState(cfg, goal, progress_history=0)
    for k in range(FRAMES):
        new = st.push(st.place(k / cfg.fps), latents[k % len(latents)])
        for t in st.ahead_targets(new):
            st.keep_prediction(t, st.context(t).history[-1])
        if st.needs_prediction(k):
            st.context(k)
        if st.scorable(k):
            st.transition(k)


def main(rounds: int) -> float:
    cfg = ModelConfig(horizon=8)  # v2.2 scores at h = 8
    latents = [torch.randn(112, 8, 8) for _ in range(64)]
    goal = torch.zeros(384)
    best = float("inf")
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(EPISODES):
            episode(cfg, latents, goal)
        best = min(best, (time.perf_counter() - t0) / (FRAMES * EPISODES) * 1e6)
    return best


if __name__ == "__main__":
    print(f"{main(int(sys.argv[1]) if len(sys.argv) > 1 else 5):.1f}")
