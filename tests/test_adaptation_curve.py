"""research.adaptation_curve reads the right rows: the pooled interval of the served reward, the
paper's reward alone, the served reward's forward-vs-reversed AUC and the adapt log's totals."""

from __future__ import annotations

import json

import pytest

from research.adaptation_curve import Point, adapt_minutes, parse_point, row, table

LOG = """[adapt] fine-tune the field ...
[adapt] fine-tune the field: 4.2 min, 8.1 CPU min
[adapt] train a progress head (label success) ...
[adapt] train a progress head (label success): 1.0 min, 1.9 CPU min
[adapt] calibrate: 0.8 min, 1.5 CPU min
[adapt] runs/a/model: 120 demonstrations, 11.5 CPU min in all
"""


def metrics(served: float) -> dict:
    iv = {"value": served, "low": served - 0.05, "high": served + 0.02}
    decoy = {"value": 0.11, "low": 0.1, "high": 0.12}
    return {
        "episodes": 108,
        "failures": 72,
        "intervals": {
            "auc": {
                "pooled": {"Dream2Reward": iv, "angle-only": decoy},
                "held-out viewpoints": {"Dream2Reward": decoy},
            }
        },
        "methods": {
            "Dream2Reward": {"auc": 0.22},
            "paper's reward (w=0)": {"auc": 0.93},
            "angle-only": {"auc": 0.33},
            "env reward (privileged)": {"auc": 0.83},
        },
        "direction": {"Dream2Reward": {"auc": 0.97}, "angle-only": {"auc": 0.44}},
    }


def test_the_curve_reads_the_served_rows_and_the_adapt_totals(tmp_path):
    for name, served in (("v7", 0.62), ("n10", 0.96)):
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps(metrics(served)))
    (tmp_path / "n10.log").write_text(LOG)
    assert adapt_minutes(LOG) == (11.5, pytest.approx(6.0))
    pts = [
        parse_point(f"0={tmp_path / 'v7'}"),
        parse_point(f"10={tmp_path}/n10:{tmp_path}/n10.log"),
    ]
    assert pts[1] == Point(10, tmp_path / "n10", tmp_path / "n10.log")
    rows = [row(p) for p in pts]
    assert rows[1]["served"] == 0.96 and rows[1]["low"] == pytest.approx(0.91)
    assert rows[1]["paper"] == 0.93 and rows[1]["reversal"] == 0.97
    assert rows[0]["cpu_min"] == 0.0 and rows[1]["cpu_min"] == 11.5
    lines = table(rows)
    assert rows[0]["env"] == 0.83
    assert lines[2] == "| 0 | 0.620 [0.570, 0.640] | nan | 0.930 | 0.970 | — |"
    assert lines[3] == "| 10 | 0.960 [0.910, 0.980] | nan | 0.930 | 0.970 | 11.5 (6.0) |"
    with pytest.raises(ValueError, match="CPU min in all"):
        adapt_minutes(LOG.rsplit("\n", 2)[0])  # a run that did not finish


def test_experts_vs_failed_leaves_out_the_failure_modes_that_succeeded(tmp_path):
    """Experts against failed episodes: a noise rollout that reached success is neither."""
    import numpy as np

    from research.adaptation_curve import experts_vs_failed

    ids = ["e0", "e1", "n-ok", "f0", "f1"]
    means = [1.0, 0.9, 0.1, 0.5, 0.95]  # the successful noise rollout scores lowest
    np.savez(
        tmp_path / "streams.npz",
        **{f"episode/{k}": v for k, v in episode_columns(ids).items()},
        success=np.array([1, 1, 1, 0, 0]),
        **{f"Dream2Reward/{i}": np.array([m]) for i, m in enumerate(means)},
    )
    modes = {"e0": "expert", "e1": "expert", "n-ok": "noise", "f0": "stall", "f1": "undo"}
    # pairs (expert, failed): (1.0 > 0.5), (1.0 > 0.95), (0.9 > 0.5), (0.9 < 0.95): 3 of 4
    assert experts_vs_failed(tmp_path, modes) == 0.75


def episode_columns(ids: list[str]) -> dict:
    from dream2reward.evaluation.comparison import EPISODE_KEYS

    cols = {k: ["x"] * len(ids) for k in EPISODE_KEYS}
    cols["id"] = ids
    return cols
