"""How sure an AUC is: percentile bootstrap intervals, resampling tasks rather than episodes.

The episodes of one task share its scene, its seeds and its expert, so they are not independent
draws: a test set of 19 tasks is closer to 19 samples than to 190. Each resample draws the
tasks with replacement and keeps every episode of each drawn task (a cluster bootstrap), so an
interval says how far the number could move on another draw of tasks like these, the question
a user of a new task asks. Differences between two methods are paired: both are computed on the
same resampled episodes, so what the methods share (the episodes' difficulty) cancels.

A resample in which a subset lacks successes or failures gives no AUC there and is left out,
which makes the interval conditional on drawing both classes: each summary counts the
resamples kept, and gives no interval when fewer than MIN_KEPT of them were. Nor does a
subset of fewer than MIN_TASKS tasks: redrawing two or three tasks says little about a new one
(one task would give a zero-width interval, a certainty it does not have).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from dream2reward.evaluation.breakdown import auc
from dream2reward.foundations.errors import InputError

LEVEL = 0.95
RESAMPLES = 1000
MIN_TASKS = 5  # fewer tasks in a subset: no interval
MIN_KEPT = 0.9  # fewer resamples holding both classes than this share: no interval


def weighted_aucs(score: np.ndarray, success: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """ROC-AUC of `score` for every row of `weights` (R × N episode multiplicities): the AUC
    of the episodes repeated that many times, ties counting one half, as `roc_auc_score` on
    the repeated arrays gives it; NaN for a row without a weighted success or failure.

    With C[i, j] = 1[s_i > s_j] + ½·1[s_i = s_j] over successes i and failures j, and a row's
    weights w⁺, w⁻: AUC = w⁺ᵀ C w⁻ / (Σw⁺ · Σw⁻), for every row in one matrix product.
    """
    score, success = np.asarray(score, float), np.asarray(success, bool)
    if not np.isfinite(score).all():
        raise InputError("episode scores must be finite to rank them (a NaN mean has no rank)")
    pos, neg = score[success], score[~success]
    c = (pos[:, None] > neg[None, :]) + 0.5 * (pos[:, None] == neg[None, :])
    wp, wn = weights[:, success], weights[:, ~success]
    den = wp.sum(1) * wn.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(den > 0, ((wp @ c) * wn).sum(1) / den, np.nan)


def _summary(point: float, draws: np.ndarray, level: float, tasks: int) -> dict:
    d = draws[np.isfinite(draws)]
    out = {"value": point, "low": float("nan"), "high": float("nan")}
    out |= {"resamples": len(d), "tasks": tasks, "why": None}
    if not np.isfinite(point):
        out["why"] = "no AUC: one class only"
    elif tasks < MIN_TASKS:
        out["why"] = f"{tasks} task{'s' * (tasks != 1)}, fewer than {MIN_TASKS}"
    elif len(d) < MIN_KEPT * len(draws):
        out["why"] = f"{len(d)} of {len(draws)} resamples held both classes"
    else:
        lo, hi = np.quantile(d, [(1 - level) / 2, (1 + level) / 2])
        out |= {"low": float(lo), "high": float(hi)}
    return out


def task_weights(cluster: Sequence[str], resamples: int, seed: int) -> np.ndarray:
    """R × N multiplicities: each row draws the tasks with replacement; an episode counts as
    often as its task was drawn."""
    names, of = np.unique(np.asarray(cluster), return_inverse=True)
    rng = np.random.default_rng(seed)
    drawn = rng.integers(len(names), size=(resamples, len(names)))
    counts = np.stack([np.bincount(row, minlength=len(names)) for row in drawn])
    return counts[:, of].astype(float)


def auc_intervals(
    means: dict[str, np.ndarray],
    success: np.ndarray,
    cluster: Sequence[str],
    subsets: dict[str, np.ndarray],
    contrasts: Sequence[tuple[str, str]] = (),
    resamples: int = RESAMPLES,
    seed: int = 0,
    level: float = LEVEL,
) -> dict:
    """Intervals for each method's AUC and each contrast's AUC difference, on each subset.

    `means[m][i]`: episode i's mean reward under method m; `cluster[i]`: its task; `subsets`:
    name -> episode indices (e.g. pooled, one protocol). Returns
    `{"auc": {subset: {method: summary}}, "difference": {subset: {"a − b": summary}}}`, each
    summary `{value, low, high, resamples, tasks, why}` (`why`: the reason low/high are NaN,
    else None); the fixed `seed` makes the report reproducible.
    """
    success = np.asarray(success, bool)
    for m, x in means.items():
        if not np.isfinite(x).all():
            raise InputError(f"{m}: every episode needs a finite mean reward for an AUC")
    weights = task_weights(cluster, resamples, seed)
    out: dict = {"auc": {}, "difference": {}, "level": level, "draws": resamples, "unit": "task"}
    for s, idx in subsets.items():
        idx = np.asarray(idx, int)
        y, w = success[idx], weights[:, idx]
        tasks = len({cluster[i] for i in idx})
        point = {m: auc(x[idx], y) for m, x in means.items()}
        draws = {m: weighted_aucs(x[idx], y, w) for m, x in means.items()}
        out["auc"][s] = {m: _summary(point[m], draws[m], level, tasks) for m in means}
        out["difference"][s] = {
            f"{a} − {b}": _summary(point[a] - point[b], draws[a] - draws[b], level, tasks)
            for a, b in contrasts
            if a in means and b in means
        }
    return out


def interval_tables(intervals: dict) -> list[str]:
    """Markdown: each method's AUC with its interval per subset, then the paired differences."""

    draws = intervals["draws"]

    def cell(x: dict, signed: bool = False) -> str:
        f = "{:+.3f}" if signed else "{:.3f}"
        if not np.isfinite(x["value"]):
            return "–"
        if x["why"]:
            return f"{f.format(x['value'])} (no interval: {x['why']})"
        kept = f" ({x['resamples']}/{draws})" if x["resamples"] < draws else ""
        return f"{f.format(x['value'])} [{f.format(x['low'])}, {f.format(x['high'])}]{kept}"

    subsets = list(intervals["auc"])
    pct = f"{intervals['level']:.0%}"
    md = [
        f"## How sure: AUC with {pct} intervals (bootstrap over tasks)",
        "",
        f"Percentile intervals from {draws} resamples of the tasks (every episode "
        "of a drawn task kept, `evaluation/interval.py`); differences are paired, on the same "
        "resamples. An interval that contains 0 is a difference these episodes cannot resolve; "
        f"none is given for fewer than {MIN_TASKS} tasks, or when under {MIN_KEPT:.0%} of the "
        "resamples held both classes (a count in brackets: resamples kept, when not all).",
        "",
        "| method | " + " | ".join(subsets) + " |",
        "|---" * (len(subsets) + 1) + "|",
    ]
    for m in intervals["auc"][subsets[0]]:
        md.append(f"| {m} | " + " | ".join(cell(intervals["auc"][s][m]) for s in subsets) + " |")
    pairs = list(intervals["difference"][subsets[0]])
    if pairs:
        md += ["", "| difference | " + " | ".join(subsets) + " |"]
        md.append("|---" * (len(subsets) + 1) + "|")
        for d in pairs:
            row = " | ".join(cell(intervals["difference"][s][d], signed=True) for s in subsets)
            md.append(f"| {d} | {row} |")
    return [*md, ""]
