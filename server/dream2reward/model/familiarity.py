"""Familiarity φ_t: how much a frame looks like the frames the model was trained on (issue 46).

The reward is only as good as the latents it reads: from a camera placement the field never
saw, v7's reward is close to noise and looks like any other. Familiarity says so, per frame,
from what the model already computes (the normalised latent n(z_t) of the scored frame):

    x_t = [mean_{hw} n(z_t), std_{hw} n(z_t)]                  (2C pooled features)
    d_t = sqrt((x_t − μ)ᵀ Σ⁻¹ (x_t − μ) / 2C)                  (Mahalanobis, per feature)
    φ_t = 1 − F(d_t)                                           ∈ [0, 1]

μ, Σ (shrunk 10 % towards its diagonal) are fitted on the frames of successful
demonstrations from the training data (`d2r familiarity`), and F is the empirical CDF of d
on held-out demonstrations (every fifth episode, never fitted on): φ_t is the fraction of
held-out training frames less typical than this one. An episode's familiarity is the 90th
percentile of φ_t over its scored frames (even its most typical tenth of frames is unlike the
training ones when it is low: from a camera placement the model never saw, every frame is at
φ_t = 0); it is *unfamiliar* below `threshold`, the `flag_percent`-th percentile (2.5) of the
held-out episodes' familiarity, so at most about 2.5 % of episodes like the training ones are
flagged (issue 46 asks for at most 5 %). The held-out episodes' values are kept to show it.
The statistic and the share were chosen on validation sets (docs/research/familiarity).

Row-wise float64 in fixed-size calls (foundations.batch_invariance): a frame's φ_t does not
depend on what else is in its batch, so streaming and offline scoring agree bitwise.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from dream2reward.foundations.batch_invariance import fixed_chunks

FILE = "familiarity.safetensors"
SHRINK = 0.1  # covariance shrinkage towards its diagonal
HELD_OUT_EVERY = 5  # every fifth reference episode calibrates F and the threshold
FLAG_QUANTILE = 2.5  # % of held-out reference episodes flagged
EPISODE_PERCENTILE = 90.0  # an episode's familiarity: this percentile of its frames' φ_t
LEVELS = 201  # stored quantiles of F


def pooled(z: torch.Tensor) -> torch.Tensor:
    """(N, C, h, w) normalised latents -> (N, 2C) float64: spatial mean and std per channel."""
    flat = z.flatten(2).double()
    return torch.cat([flat.mean(2), flat.std(2)], 1)


@dataclass(frozen=True, eq=False)
class Familiarity:
    mu: torch.Tensor  # (2C,) float64
    precision: torch.Tensor  # (2C, 2C) float64, Σ⁻¹
    quantiles: torch.Tensor  # (LEVELS,) float64, d at F = 0, 1/(LEVELS−1), …, 1
    threshold: float  # an episode whose familiarity (episode_familiarity) is below it is unfamiliar
    reference_episodes: int = 0  # episodes fitted on + held out (what the model card cites)
    # the held-out reference episodes' familiarity, ascending (the threshold is a percentile)
    held_out: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.float64))

    def distance(self, z: torch.Tensor) -> torch.Tensor:
        """d_t of each frame latent (N, C, h, w), row-wise."""

        def run(rows: torch.Tensor) -> torch.Tensor:
            d = pooled(rows) - self.mu
            return ((d @ self.precision) * d).sum(1).div(d.shape[1]).clamp_min(0).sqrt()

        return fixed_chunks(run, z)

    def __call__(self, z: torch.Tensor) -> torch.Tensor:
        """φ_t ∈ [0, 1] of each frame latent (N, C, h, w), float64."""
        return 1.0 - cdf(self.distance(z), self.quantiles)

    def unfamiliar(self, phi: np.ndarray) -> bool:
        """An episode (its frames' φ_t, NaN where not scored) is unfamiliar."""
        return bool(episode_familiarity(phi) < self.threshold)  # False for NaN (none scored)

    @classmethod
    def fit(
        cls, episodes: Sequence[torch.Tensor], flag_percent: float = FLAG_QUANTILE
    ) -> Familiarity:
        """From the normalised latents (T, C, h, w) of each reference episode, in a fixed
        order: every HELD_OUT_EVERY-th is held out for F and the threshold, the
        `flag_percent`-th percentile of their familiarity (episode_familiarity)."""
        if not 0 <= flag_percent < 50:
            raise ValueError(f"flag_percent must be in [0, 50), got {flag_percent}")
        if len(episodes) < 2 * HELD_OUT_EVERY:
            raise ValueError(
                f"familiarity needs at least {2 * HELD_OUT_EVERY} demonstrations, got "
                f"{len(episodes)}"
            )
        fit = [pooled(z) for i, z in enumerate(episodes) if i % HELD_OUT_EVERY]
        x = torch.cat(fit)
        mu = x.mean(0)
        cov = torch.cov(x.T)
        cov = (1 - SHRINK) * cov + SHRINK * torch.diag(torch.diag(cov))
        precision = torch.linalg.inv(cov + 1e-6 * torch.eye(len(cov), dtype=cov.dtype))
        precision = precision.contiguous()  # as loaded: the layout decides the rounding
        probe = cls(mu, precision, torch.zeros(LEVELS, dtype=torch.float64), 0.0)
        held = [probe.distance(z) for i, z in enumerate(episodes) if not i % HELD_OUT_EVERY]
        levels = torch.linspace(0, 1, LEVELS, dtype=torch.float64)
        quantiles = torch.quantile(torch.cat(held), levels)
        phi = sorted(episode_familiarity((1.0 - cdf(d, quantiles)).numpy()) for d in held)
        threshold = float(np.percentile(phi, flag_percent))
        medians = torch.tensor(phi, dtype=torch.float64)
        return cls(mu, precision, quantiles, threshold, len(episodes), medians)

    def save(self, path: str | Path) -> Path:
        out = Path(path) / FILE
        save_file(
            {
                k: getattr(self, k).contiguous()
                for k in ("mu", "precision", "quantiles", "held_out")
            },
            str(out),
            metadata={
                "threshold": repr(self.threshold),
                "reference_episodes": str(self.reference_episodes),
            },
        )
        return out

    @classmethod
    def load(cls, path: str | Path) -> Familiarity | None:
        """The checkpoint's familiarity, None where it has none (φ_t is then NaN)."""
        f = Path(path) / FILE
        if not f.is_file():
            return None
        from safetensors import safe_open

        with safe_open(str(f), "pt") as h:
            meta = h.metadata() or {}
        t = load_file(str(f))
        return cls(
            t["mu"].double(),
            t["precision"].double(),
            t["quantiles"].double(),
            float(meta.get("threshold", "0")),
            int(meta.get("reference_episodes", "0")),
            t.get("held_out", torch.zeros(0)).double(),
        )


def episode_familiarity(phi: np.ndarray) -> float:
    """An episode's familiarity: the EPISODE_PERCENTILE-th percentile of its frames' φ_t (NaN
    entries, frames not scored, left out; NaN for none)."""
    phi = np.asarray(phi, dtype=np.float64)
    phi = phi[np.isfinite(phi)]
    return float(np.percentile(phi, EPISODE_PERCENTILE)) if len(phi) else float("nan")


def cdf(d: torch.Tensor, quantiles: torch.Tensor) -> torch.Tensor:
    """F(d): linear between the stored quantiles, 0 below the first, 1 above the last."""
    levels = torch.linspace(0, 1, len(quantiles), dtype=torch.float64)
    i = torch.searchsorted(quantiles, d.contiguous()).clamp(1, len(quantiles) - 1)
    lo, hi = quantiles[i - 1], quantiles[i]
    frac = ((d - lo) / (hi - lo).clamp_min(1e-12)).clamp(0, 1)
    out = levels[i - 1] + frac * (levels[i] - levels[i - 1])
    return torch.where(d <= quantiles[0], 0.0, torch.where(d >= quantiles[-1], 1.0, out))
