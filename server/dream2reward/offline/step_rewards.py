"""The reward of every env step of a labelled episode, from the rewards of its frames.

The offline twin of the Gym wrappers' rule (`dream2reward_client.step_reward`), so a relabelled
dataset gives the agent what the online wrapper would have: step t (observation t -> t + 1)
takes the latest scored frame at or before observation t + 1's time. By `between`:

- "hold":   that frame's reward;
- "spread": that frame's reward / n, n the env steps it covers (up to the next scored frame;
            the last one up to the next frame, or one median frame gap), so an episode's
            return is the sum of its frame rewards whatever the control rate.

Steps before the first scored frame (the first h grid steps) get `not_ready` and ready=False.
"""

from __future__ import annotations

import numpy as np

EPS = 1e-9  # seconds: a step at a frame's time belongs to that frame (the grid's tolerance)


def step_rewards(
    frame_times: np.ndarray,
    frame_values: np.ndarray,
    frame_valid: np.ndarray,
    step_times: np.ndarray,
    between: str = "hold",
    not_ready: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """(rewards (T,), ready (T,)) for the T steps between the T + 1 `step_times`."""
    if between not in ("hold", "spread"):
        raise ValueError(f"between must be 'hold' or 'spread', got {between!r}")
    keep = np.asarray(frame_valid, bool) & np.isfinite(frame_values)
    times = np.asarray(frame_times, np.float64)[keep]
    values = np.asarray(frame_values, np.float64)[keep]
    ends = np.asarray(step_times, np.float64)[1:]  # step t ends at observation t + 1
    owner = np.searchsorted(times, ends + EPS, side="right") - 1
    ready = owner >= 0
    rewards = np.full(len(ends), float(not_ready))
    if not ready.any():
        return rewards, ready
    reward = values[owner[ready]]
    if between == "spread":
        bounds = np.append(times[1:], _after(np.asarray(frame_times, np.float64), times[-1]))
        all_ends = _step_ends(step_times, until=bounds[-1])
        covers = np.searchsorted(all_ends, bounds - EPS) - np.searchsorted(all_ends, times - EPS)
        reward = reward / np.maximum(covers, 1)[owner[ready]]
    rewards[ready] = reward
    return rewards, ready


def _after(frame_times: np.ndarray, last: float) -> float:
    """Where the last scored frame's span ends: the next frame, else one median frame gap on
    (the grid's next frame), else the episode's end (a single frame)."""
    later = frame_times[frame_times > last + EPS]
    if len(later):
        return float(later[0])
    return last + float(np.median(np.diff(frame_times))) if len(frame_times) > 1 else np.inf


def _step_ends(step_times: np.ndarray, until: float) -> np.ndarray:
    """The step end times, extended past the episode's end at its last step length up to
    `until`, so the last frame's span counts the steps it would cover online."""
    t = np.asarray(step_times, np.float64)
    if not np.isfinite(until):
        return t[1:]
    dt = t[-1] - t[-2] if len(t) > 1 else 1.0
    n = int(np.ceil(max(until - t[-1], 0.0) / dt)) + 1
    return np.concatenate([t[1:], t[-1] + dt * np.arange(1, n + 1)])
