"""Reward-trace plots. The EMA (coefficient 0.35) is for display only."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from dream2reward.model.reward import ema_smooth
from dream2reward.model.scores import EpisodeScores


def plot_trace(scores: EpisodeScores, path: str | Path, title: str | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = scores.timestamps - scores.timestamps[0]
    raw = np.where(scores.valid, scores.raw, np.nan)
    fig, (ax1, ax2) = plt.subplots(
        2, 1, figsize=(8, 5), sharex=True, gridspec_kw={"height_ratios": [2, 1]}
    )
    ax1.plot(t, raw, color="tab:blue", alpha=0.3, lw=1, marker=".", label="raw")
    ax1.plot(t, ema_smooth(raw), color="tab:blue", lw=2, label="raw (EMA 0.35, display)")
    ax1.axhline(0, color="grey", lw=0.5)
    top = np.nanmax(raw) if np.isfinite(raw).any() else 1.0  # raw + w·p_t may pass 1
    ax1.set_ylim(-1.05, max(1.05, top + 0.05))
    ax1.set_ylabel("reward")
    ax1.legend(loc="lower left", fontsize=8)
    ax1.set_title(title or f"{scores.task!r}: mean raw {scores.mean_raw:+.3f}")
    ax2.plot(t, np.where(scores.valid, scores.angular, np.nan), label="angular a_t")
    ax2.plot(t, np.where(scores.valid, scores.magnitude, np.nan), label="magnitude r_mag")
    if np.isfinite(scores.progress[scores.valid]).any():  # a model with a progress head
        ax2.plot(t, np.where(scores.valid, scores.progress, np.nan), label="progress p_t")
    ax2.set_ylim(-1.05, 1.05)
    ax2.set_xlabel("time (s)")
    ax2.legend(loc="lower left", fontsize=8)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
