"""Bootstrap intervals of AUCs (evaluation/interval.py): exact on known cases, and covering
the true AUC as often as they claim when tasks differ."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.metrics import roc_auc_score

from dream2reward.evaluation.interval import (
    MIN_TASKS,
    auc_intervals,
    interval_tables,
    task_weights,
    weighted_aucs,
)
from dream2reward.foundations.errors import InputError


def _tasks(n_tasks: int, per: int) -> list[str]:
    return [f"t{i}" for i in range(n_tasks) for _ in range(per)]


def test_weighted_auc_is_roc_auc_of_the_repeated_episodes():
    rng = np.random.default_rng(0)
    score = np.round(rng.normal(size=40), 1)  # rounded: ties count one half, as in sklearn
    success = rng.random(40) < 0.4
    cluster = _tasks(8, 5)
    w = task_weights(cluster, resamples=50, seed=3)
    got = weighted_aucs(score, success, w)
    for row, auc in zip(w, got, strict=True):
        rep = np.repeat(np.arange(40), row.astype(int))
        y = success[rep]
        want = roc_auc_score(y, score[rep]) if 0 < y.sum() < len(y) else np.nan
        np.testing.assert_allclose(auc, want, rtol=0, atol=1e-12)
    assert np.all(w.sum(1) == 40)  # every row draws 8 tasks of 5 episodes
    assert np.all(np.isin(w, np.arange(9)))


def test_known_cases_perfect_separation_identical_methods_and_one_class_subsets():
    success = np.array([True, False] * 10)
    perfect = success.astype(float)
    noisy = perfect + np.random.default_rng(1).normal(0, 0.8, 20)
    means = {"perfect": perfect, "noisy": noisy, "copy": noisy.copy()}
    idx = np.arange(20)
    r = auc_intervals(
        means,
        success,
        _tasks(5, 4),
        {"all": idx, "successes only": idx[success]},
        contrasts=[("noisy", "copy"), ("perfect", "noisy")],
        resamples=200,
    )
    p = r["auc"]["all"]["perfect"]
    assert (p["value"], p["low"], p["high"]) == (1.0, 1.0, 1.0)
    d = r["difference"]["all"]["noisy − copy"]
    assert (d["value"], d["low"], d["high"]) == (0.0, 0.0, 0.0)  # paired: the same resamples
    n = r["auc"]["all"]["noisy"]
    assert 0.0 <= n["low"] <= n["value"] <= n["high"] <= 1.0 and n["resamples"] == 200
    assert r["difference"]["all"]["perfect − noisy"]["low"] >= 0.0
    one = r["auc"]["successes only"]["noisy"]  # no failures: no AUC, never a number
    assert np.isnan(one["value"]) and np.isnan(one["low"]) and one["resamples"] == 0
    assert one["why"] == "no AUC: one class only" and n["why"] is None and n["tasks"] == 5
    again = auc_intervals(means, success, _tasks(5, 4), {"all": idx}, resamples=200)
    assert again["auc"]["all"] == r["auc"]["all"]  # a fixed seed: the same report
    other = auc_intervals(means, success, _tasks(5, 4), {"all": idx}, resamples=200, seed=1)
    assert other["auc"]["all"]["noisy"] != n


def test_task_bootstrap_covers_the_true_auc_where_an_episode_bootstrap_does_not():
    """Tasks with their own separation (as Meta-World's): 12 tasks of 10 episodes, 200 test
    sets. Resampling episodes ignores that the next test set brings other tasks and covers
    the population AUC far less often than it claims; resampling tasks nearly as claimed."""

    def draw(rng, tasks=12, per=10):
        sep = rng.normal(1.0, 1.2, size=tasks)
        success = rng.random((tasks, per)) < 0.45
        score = sep[:, None] * success + rng.normal(0, 0.5, (tasks, per))
        return score.ravel(), success.ravel()

    rng = np.random.default_rng(1)
    truth = roc_auc_score(*draw(rng, tasks=50_000)[::-1])
    hits = {"task": 0, "episode": 0}
    for k in range(200):
        score, success = draw(rng)
        idx = np.arange(len(score))
        for unit, cluster in (("task", _tasks(12, 10)), ("episode", [str(i) for i in idx])):
            r = auc_intervals({"m": score}, success, cluster, {"all": idx}, seed=k)
            hits[unit] += r["auc"]["all"]["m"]["low"] <= truth <= r["auc"]["all"]["m"]["high"]
    assert hits["task"] / 200 >= 0.85, hits  # nominal 0.95; 12 clusters run a little narrow
    assert hits["episode"] / 200 <= 0.75, hits


def test_no_interval_from_too_few_tasks_or_too_few_resamples_holding_both_classes():
    """Redrawing one task always draws it again: a zero-width interval would claim a
    certainty the data lacks. Failures all in one task of twelve: most resamples miss them,
    and an interval of the rest would be conditional on drawing it. Both are said, not shown."""
    rng = np.random.default_rng(0)
    score, success = rng.normal(size=20), np.array([True, False] * 10)
    one = auc_intervals(
        {"m": score, "n": -score}, success, ["t"] * 20, {"all": np.arange(20)}, [("m", "n")]
    )
    for x in (one["auc"]["all"]["m"], one["difference"]["all"]["m − n"]):
        assert np.isfinite(x["value"]) and np.isnan(x["low"]) and np.isnan(x["high"])
        assert x["why"] == f"1 task, fewer than {MIN_TASKS}"
    cluster = _tasks(12, 5)
    success = np.ones(60, bool)
    success[[0, 1, 2]] = False  # every failure in task t0
    r = auc_intervals({"m": rng.normal(size=60)}, success, cluster, {"all": np.arange(60)})
    x = r["auc"]["all"]["m"]
    assert np.isnan(x["low"]) and x["why"].endswith(" of 1000 resamples held both classes")
    assert 0.5 * 1000 < x["resamples"] < 0.9 * 1000  # P(t0 drawn) = 1 - (11/12)^12 = 0.65
    table = "\n".join(interval_tables(r))
    assert "(no interval: " in table and "resamples held both classes)" in table


def test_weighted_auc_refuses_what_it_cannot_rank_and_takes_any_label_dtype():
    score, w = np.array([0.1, 0.4, 0.35, 0.8]), np.ones((1, 4))
    labels = np.array([0, 0, 1, 1])
    assert weighted_aucs(score, labels, w) == weighted_aucs(score, labels.astype(bool), w) == 0.75
    with pytest.raises(InputError, match="must be finite"):
        weighted_aucs(np.array([0.1, np.nan, 0.3, 0.2]), labels, w)
    with pytest.raises(InputError, match="m: every episode needs a finite mean"):
        auc_intervals(
            {"m": np.array([0.1, np.nan, 0.3, 0.2])}, labels, ["a"] * 4, {"all": np.arange(4)}
        )
