"""The client's small typed values: Episode, FrameResult, EpisodeResult, ModelInfo, errors."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import grpc


@dataclass(frozen=True)
class Episode:
    """What to open a stream for."""

    # Natural-language goal.
    task: str
    # Reuse to resume a session; None lets the server assign one.
    session_id: str | None = None
    # Stream frame rate when `score` is called without timestamps; None: the model's grid rate.
    fps: float | None = None
    # Also return per-task normalised rewards (if the model is calibrated).
    normalized: bool = False
    # The claim on the session: a detached session resumes only with its owner's token. None:
    # a new random one; pass a dropped stream's `ScoreStream.owner_token` to continue its
    # session from another client object.
    owner_token: str | None = None


@dataclass(frozen=True)
class FrameResult:
    """The server's answer for one frame. `ready` is False while no reward exists (the first
    h grid steps, off-grid frames) and for rejected frames, whose `error` says why."""

    index: int
    ready: bool
    raw: float = math.nan
    angular: float = math.nan
    magnitude: float = math.nan
    log_ratio: float = math.nan
    normalized: float = math.nan
    grid_step: int = -1
    # p_t ∈ [0, 1] of the model's progress head (NaN without one); raw adds w·p_t
    # (ModelInfo.progress_weight)
    progress: float = math.nan
    # φ_t ∈ [0, 1]: how much the frame looks like the model's training frames (the fraction
    # of held-out training frames less typical); NaN when not ready or none is fitted. An
    # episode whose familiarity (EpisodeResult.familiarity) is below
    # ModelInfo.familiarity_threshold is unfamiliar
    familiarity: float = math.nan
    error: str | None = None
    error_code: str | None = None
    server_ms: float = math.nan
    queue_ms: float = math.nan


@dataclass(frozen=True)
class EpisodeResult:
    results: list[FrameResult]
    mean_raw: float

    @property
    def raw(self) -> list[float]:
        return [r.raw for r in self.results]

    @property
    def familiarity(self) -> float:
        """The episode's familiarity: the 90th percentile of its ready frames' φ_t (NaN:
        none), the server's rule (dream2reward.model.familiarity.episode_familiarity)."""
        import numpy as np

        phi = [r.familiarity for r in self.results if r.ready and r.familiarity == r.familiarity]
        return float(np.percentile(np.array(phi, dtype=np.float64), 90.0)) if phi else math.nan


class _Named(dict):
    """A dict of the server's named values whose keys are attributes too."""

    what = "value"

    def __getattr__(self, name: str):
        try:
            return self[name]
        except KeyError:
            known = ", ".join(self)
            raise AttributeError(f"no {self.what} {name!r}; the server's: {known}") from None


class Limits(_Named):
    """The server's limits by setting name (`max_sessions`, `max_frame_bytes`, ...): a dict, and
    each limit an attribute too (`info.limits.max_sessions`), like the rest of ModelInfo."""

    what = "limit"


class RewardConstants(_Named):
    """The reward's constants as served, by the paper's names: `eps_num` (ε_num), `tau_m` (τ_m),
    `lambda_pen` (λ_pen), `eps_rest` (ε_rest); a dict, and each an attribute too."""

    what = "reward constant"


@dataclass(frozen=True)
class ModelInfo:
    model_version: str
    server_version: str
    vision_encoder: str
    language_encoder: str
    latent_shape: tuple[int, ...]
    history: int
    horizon: int
    offsets: tuple[int, ...]
    fps: float
    ode_steps: int
    input_size: int
    calibrated: bool
    readout: str
    precompute: bool
    batching: bool
    threads: int = 0
    limits: Limits = field(default_factory=lambda: Limits())
    # batch sizes (lo, hi) verified bitwise batch-invariant on the server's machine
    field_call_sizes: tuple[int, int] = (0, 0)
    encoder_call_sizes: tuple[int, int] = (0, 0)
    torch_version: str = ""
    # the reward's constants as served: eps_num (ε_num), tau_m (τ_m), lambda_pen (λ_pen),
    # eps_rest (ε_rest, the cosine's rest coordinate; 0 = the paper's cosine)
    reward: RewardConstants = field(default_factory=lambda: RewardConstants())
    # 5th percentile of training displacement norms (normalised latents); 0 if not stored
    motion_floor: float = 0.0
    flow_target: str = ""  # "endpoint" (the paper) or "displacement"
    server_id: str = ""  # the replica that answered (behind a load balancer: one of several)
    # s: grid steps between the H context latents (1 = consecutive, the paper's)
    history_stride: int = 1
    # w: raw is the alignment reward plus w·progress (0: the paper's reward)
    progress_weight: float = 0.0
    has_progress_head: bool = False  # FrameResult.progress is set
    # settings this server changed from the checkpoint's (`d2r serve --set`), as served;
    # empty: the checkpoint's own. Not empty: the checkpoint's calibration does not hold.
    inference_overrides: dict[str, str] = field(default_factory=dict)
    # what the field was trained on: where its reward is trusted (servers before it: empty)
    training: TrainingScope = field(default_factory=lambda: TrainingScope())
    # an episode whose familiarity (EpisodeResult.familiarity) is below it is outside what
    # the model was trained on (at most about 2.5 % of held-out training episodes are);
    # NaN: the model has none fitted
    familiarity_threshold: float = math.nan

    def unfamiliar(self, episode_familiarity: float) -> bool:
        """Whether an episode of this familiarity (EpisodeResult.familiarity) is outside what
        the model was trained on: its rewards are not to be trusted there."""
        return episode_familiarity < self.familiarity_threshold  # False for NaN

    @property
    def tasks(self) -> tuple[str, ...]:
        """The instruction texts the served field was trained on (every wording)."""
        return self.training.tasks

    @property
    def context_span(self) -> int:
        """Grid frames a stream must keep to rebuild a session: (H - 1)·s + h + 1."""
        return (self.history - 1) * self.history_stride + self.horizon + 1


@dataclass(frozen=True)
class TrainingScope:
    """The demonstrations the served field was trained on (`ModelInfo.training`)."""

    tasks: tuple[str, ...] = ()  # instruction texts, every wording trained on
    # camera placements: Meta-World camera names or orbit distributions (data/viewpoint.py)
    viewpoints: tuple[str, ...] = ()
    episodes: int = 0  # successful demonstrations

    def knows(self, task: str) -> bool:
        """Whether `task` is one of the instruction texts the field was trained on."""
        return task in self.tasks


class RewardServerError(Exception):
    """A call ended with a gRPC status; `code` is the grpc.StatusCode."""

    def __init__(self, code: grpc.StatusCode, message: str):
        self.code = code
        self.message = message
        super().__init__(f"{code.name}: {message}")


class InvalidFrameError(RewardServerError, ValueError):
    """A frame refused by the client before it was sent (wrong shape, dtype or timestamp), with
    the code the server would give it (INVALID_ARGUMENT); the message says what to send
    instead. The stream is unchanged and stays usable."""

    def __init__(self, message: str):
        super().__init__(grpc.StatusCode.INVALID_ARGUMENT, message)


class PooledNormalizationWarning(UserWarning):
    """A stream asked for `normalized` on a task the model has no calibration of its own for:
    the statistics pooled over its calibrated tasks are used (`ScoreStream.normalized_pooled`)."""


class ViewMismatchError(InvalidFrameError):
    """An env's frames differ from the model's training frames (camera, orientation, size);
    the message says how to make the env render what the model was trained on."""
