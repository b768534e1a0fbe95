"""The reward of every env step, when only grid frames are scored.

A grid frame's reward r_g scores the transition that ends at it. The env steps from that
grid frame up to the next one (its `span`, n steps) get, by `between`:

- "hold"   (default): r_g at each of them: the reward keeps the model's per-step scale and an
           episode's return is about n × the sum of grid rewards;
- "spread": r_g / n at each of them: an episode's return is the sum of grid rewards, whatever
           the env's control rate.

Both are causal (a step never waits for a later frame). Until the first reward exists (the
first h grid steps) every step gets `not_ready`.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import grpc

from dream2reward_client.types import FrameResult, RewardServerError
from dream2reward_client.view import ON_MISMATCH

BETWEEN = ("hold", "spread")
USES = ("raw", "normalized")
MODES = ("replace", "add")


@dataclass(frozen=True)
class RewardSettings:
    """What every reward wrapper (Dream2RewardWrapper, Dream2RewardVectorWrapper, RewardVecEnv)
    gives the agent: one definition of each option, passed to the wrappers as keywords."""

    # "replace": the Dream2Reward reward; "add": env reward + scale · Dream2Reward reward.
    mode: str = "replace"
    scale: float = 1.0
    # "normalized" ((raw - μ_task) / σ_task; the model card's choice for RL) or "raw".
    use: str = "normalized"
    # Reward of the env steps between grid frames: "hold" or "spread" (see module docstring).
    between: str = "hold"
    # Reward of the steps before the first grid reward exists.
    not_ready_reward: float = 0.0
    # The training view frames are checked against: "model" (the served model's), a
    # view.TrainingView, or None (no check); and what a mismatch does.
    expect: object = "model"
    on_mismatch: str = "raise"

    def __post_init__(self) -> None:
        for name, allowed in (
            ("mode", MODES),
            ("use", USES),
            ("between", BETWEEN),
            ("on_mismatch", ON_MISMATCH),
        ):
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")

    def combine(self, env_reward, d2r):
        """The reward the agent sees."""
        return d2r if self.mode == "replace" else env_reward + self.scale * d2r


class StepRewards:
    """One env's reward state within an episode."""

    def __init__(self, config: RewardSettings, task: str):
        self.config, self.task = config, task
        self.last: FrameResult | None = None  # the latest grid frame's result
        self._value, self._span = math.nan, 1

    def scored(self, result: FrameResult, span: int) -> None:
        """A grid frame's result; `span`: env steps until the next grid frame."""
        if result.error is not None:
            raise RewardServerError(
                grpc.StatusCode.INVALID_ARGUMENT,
                f"the server refused a grid frame ({result.error_code}): {result.error}",
            )
        self.last, self._span = result, max(1, span)
        if result.ready:
            self._value = getattr(result, self.config.use)
            if math.isnan(self._value):  # normalized without calibration for this task
                raise RewardServerError(
                    grpc.StatusCode.INVALID_ARGUMENT,
                    f"the server has no calibration for task {self.task!r}, so 'normalized' "
                    "is NaN; use='raw', or calibrate the model (d2r calibrate)",
                )

    def reward(self) -> float:
        """This env step's reward."""
        if math.isnan(self._value):
            return self.config.not_ready_reward
        return self._value / self._span if self.config.between == "spread" else self._value

    @property
    def ready(self) -> bool:
        return not math.isnan(self._value)

    def info(self, fresh: bool) -> dict:
        """info["d2r"]: the latest grid frame's result, `fresh` when it came with this step."""
        out = asdict(self.last) if self.last is not None else {}
        out.update(ready=self.ready, fresh=fresh, reward=self.reward())
        return out
