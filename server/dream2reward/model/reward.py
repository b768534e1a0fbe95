"""The transition-alignment reward (paper Eqs. cosine, r_mag, per_cand, final_score).

Symbols. For the transition ending at grid step t over the deployment horizon h:

    u = Δz_t^cand = z_t - z_{t-h}          observed (candidate) displacement
    v = Δẑ_t^+    = x_1 - z_{t-h}          predicted successful displacement

    a_t     = <u, v> / (‖u‖ ‖v‖ + ε_num)                       angular alignment, r^ang = a_t
    ρ_t     = (‖v‖ + ε_num) / (‖u‖ + ε_num)                    magnitude ratio
    r^mag_t = exp(-|log ρ_t| / τ_m)                            magnitude agreement
    s_t     = r^ang_t · r^mag_t                                core score
    r^raw_t = clip(s_t - λ_pen (1 - r^mag_t), -1, 1)           raw reward

with ε_num = 1e-6, τ_m = 1, λ_pen = 0.3. Displacements are flattened latents (C·h·w).

Rest coordinate (ours, off in the paper's setting ε_rest = 0): with ε_rest > 0 the cosine is
taken between (u, ε_rest) and (v, ε_rest), a constant "at rest" coordinate appended to both:

    a_t = (<u, v> + ε_rest²) / sqrt((‖u‖² + ε_rest²)(‖v‖² + ε_rest²))

It is still in [-1, 1] (Cauchy–Schwarz) and equals the plain cosine once both norms are well
above ε_rest; when both are below it (the field predicts a held state and the arm holds) a_t
tends to 1 instead of the cosine of two jitters, and when only the observation is still,
a_t ≈ ε_rest / ‖v‖ → 0. MODEL_CARD.md gives its measurements.
Normalisation for policy learning (Eq. rl_reward): r_t = (q_t - μ) / σ with per-task μ, σ
held fixed. Display smoothing (plots only): causal EMA, coefficient 0.35.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np
import torch


@dataclass(frozen=True)
class RewardParams:
    # ε_num: numerical stabiliser in the cosine and the norm ratio.
    eps_num: float = 1e-6
    # τ_m: temperature of the magnitude agreement.
    tau_m: float = 1.0
    # λ_pen: weight of the magnitude-shortfall penalty.
    lambda_pen: float = 0.3
    # ε_rest: the "at rest" coordinate appended to u and v in the cosine (0: the paper's a_t).
    eps_rest: float = 0.0

    def __post_init__(self) -> None:
        if not (self.eps_num >= 0 and self.eps_rest >= 0 and self.tau_m > 0):
            raise ValueError(
                f"reward constants out of range: eps_num={self.eps_num} and "
                f"eps_rest={self.eps_rest} must be >= 0, tau_m={self.tau_m} > 0"
            )


class Readout(str, Enum):
    """Which score is the reward: the full product or one factor (the paper's ablations)."""

    FULL = "full"  # r^raw as above
    ANGLE = "angle"  # a_t alone (magnitude term removed)
    MAGNITUDE = "magnitude"  # r^mag_t alone (angular term removed)


@dataclass(frozen=True)
class RewardTerms:
    """Per-transition components, each of shape (N,) float64."""

    raw: torch.Tensor
    angular: torch.Tensor
    magnitude: torch.Tensor
    log_ratio: torch.Tensor  # log ρ_t (signed: > 0 means the candidate moved too little)
    progress: torch.Tensor | None = None  # p_t of the progress head (the engine's readout)
    familiarity: torch.Tensor | None = None  # φ_t of z_t (model.familiarity; engine's readout)


def alignment_reward(
    u: torch.Tensor,
    v: torch.Tensor,
    p: RewardParams = RewardParams(),
    readout: Readout = Readout.FULL,
) -> RewardTerms:
    """u, v: (N, ...) candidate and predicted displacements -> RewardTerms (float64)."""
    u = u.reshape(len(u), -1).double()  # (N, D)
    v = v.reshape(len(v), -1).double()
    nu = torch.linalg.vector_norm(u, dim=1)  # (N,)
    nv = torch.linalg.vector_norm(v, dim=1)
    if p.eps_rest > 0:
        r2 = p.eps_rest * p.eps_rest
        a = ((u * v).sum(1) + r2) / torch.sqrt((nu * nu + r2) * (nv * nv + r2))
    else:
        a = (u * v).sum(1) / (nu * nv + p.eps_num)
    log_rho = torch.log(nv + p.eps_num) - torch.log(nu + p.eps_num)
    r_mag = torch.exp(-log_rho.abs() / p.tau_m)
    if readout is Readout.FULL:
        raw = torch.clamp(a * r_mag - p.lambda_pen * (1.0 - r_mag), -1.0, 1.0)
    elif readout is Readout.ANGLE:
        raw = a
    else:
        raw = r_mag
    return RewardTerms(raw=raw, angular=a, magnitude=r_mag, log_ratio=log_rho)


def normalize(q: np.ndarray, mu: float, sigma: float) -> np.ndarray:
    """r = (q - μ) / σ (Eq. rl_reward), μ and σ fixed per task."""
    return (np.asarray(q, dtype=np.float64) - mu) / sigma


def with_progress(raw, progress, weight: float):
    """r_t = r^raw_t + w·p_t: the paper's reward plus w times a progress estimate p_t ∈ [0, 1]
    of the same step (not the paper's: an episode-level term for failures that end in the wrong
    state after locally plausible motion; model.progress_head). float64 arrays or tensors."""
    return raw + weight * progress


def ema_smooth(x: np.ndarray, coef: float = 0.35) -> np.ndarray:
    """Causal EMA for display only: y_t = coef·y_{t-1} + (1-coef)·x_t; NaN steps are skipped
    (their output is NaN and they do not update the state). Never applied to returned rewards."""
    x = np.asarray(x, dtype=np.float64)
    y = np.full_like(x, np.nan)
    state = None
    for i, xi in enumerate(x):
        if np.isnan(xi):
            continue
        state = xi if state is None else coef * state + (1.0 - coef) * xi
        y[i] = state
    return y
