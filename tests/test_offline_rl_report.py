"""The offline-RL example's report (examples/offline_rl/report.py): summary table and curves
for a full run, and for a run of a subset of methods (a check or a resumed run)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from example_module import example_module

report = example_module("offline_rl", "report")

ALL = tuple(report.LABELS)


def _results(out: Path, tasks, methods, seeds=2) -> None:
    rows = [
        {"task": t, "method": m, "seed": s, "step": step, "episodes": 10 if step < 2 else 20,
         "success": round(0.1 * ((s + step + len(m)) % 10), 1)}
        for t in tasks for m in methods for s in range(seeds) for step in (1, 2)
    ]  # fmt: skip
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    stats = {t: {"episodes": 80, "successful": 0.25} for t in tasks}
    (out / "data.json").write_text(json.dumps(stats))


@pytest.mark.parametrize(
    "tasks,methods",
    [(("door-open-v3", "window-open-v3"), ALL), (("drawer-open-v3",), ("bc",))],
    ids=["full", "bc-only"],
)
def test_report_writes_the_table_and_the_curves(tmp_path, tasks, methods):
    _results(tmp_path, tasks, methods)
    report.write_report(tmp_path)
    table = (tmp_path / "summary.md").read_text()
    assert "| method | " + " | ".join(sorted(tasks)) + " | mean | per seed |" in table
    assert "0.25 of 80" in table and "20 evaluation episodes per seed, after 2 gradient" in table
    rows = [line for line in table.splitlines() if line.startswith("| ") and "±" in line]
    assert sum(line.count("±") for line in rows) == len(methods) * len(tasks)  # every task
    assert sum(line.count(" [") for line in rows) == len(methods)  # and the mean's interval
    assert (tmp_path / "curves.png").stat().st_size > 1000
