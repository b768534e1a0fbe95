"""The episode log of an online run (OUT/episodes.jsonl) and the figures read from it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


class Tally:
    """Each env's running return, Meta-World's shaped return and success flag; a finished
    episode's row when its env is done (a VecEnv step's rewards, infos and dones)."""

    def __init__(self, envs: int):
        self.ret, self.env_ret, self.won = np.zeros(envs), np.zeros(envs), np.zeros(envs, bool)

    def step(self, rewards, infos, dones) -> list[dict]:
        self.ret += rewards
        rows = []
        for i, info in enumerate(infos):
            self.env_ret[i] += info["env_reward"]
            self.won[i] |= bool(info.get("success", 0.0))
            if dones[i]:
                rows.append(
                    {
                        "return": float(self.ret[i]),
                        "env_return": float(self.env_ret[i]),  # Meta-World's shaped reward
                        "success": bool(self.won[i]),
                    }
                )
                self.ret[i], self.env_ret[i], self.won[i] = 0.0, 0.0, False
        return rows


def read_episodes(path: Path) -> list[dict]:
    if not path.exists():
        return []
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]


def truncate_episodes(path: Path, env_steps: int) -> None:
    """Drop the rows written after the checkpoint at `env_steps` (a chunk killed mid-way)."""
    rows = read_episodes(path)
    kept = [r for r in rows if r["env_steps"] <= env_steps]
    if len(kept) != len(rows):
        path.write_text("".join(json.dumps(r) + "\n" for r in kept))


def final_block(rows: list[dict], env_steps: int, share: float) -> dict:
    """Means over the episodes that ended in the last `share` of the run's env steps: the figure
    a run is reported by (its end, not its best block)."""
    start = env_steps - share * env_steps
    last = [r for r in rows if r["env_steps"] > start]
    mean = {k: float(np.mean([r[k] for r in last])) if last else None for k in _KEYS}
    return {"from": int(start), "episodes": len(last), **mean}


def success_curve(rows: list[dict], block: int, env_steps: int) -> tuple[np.ndarray, np.ndarray]:
    """Success rate of the episodes ending in each block of `block` env steps: (block ends, rate);
    a block with no episode is NaN."""
    ends = np.arange(block, env_steps + block, block)
    rate = np.full(len(ends), np.nan)
    steps = np.array([r["env_steps"] for r in rows])
    won = np.array([r["success"] for r in rows], float)
    for j, end in enumerate(ends):
        inside = (steps > end - block) & (steps <= end)
        if inside.any():
            rate[j] = won[inside].mean()
    return ends, rate


_KEYS = ("success", "env_return", "return")
