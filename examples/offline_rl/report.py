"""OUT/summary.md and OUT/curves.png from OUT/results.jsonl (examples/offline_rl/run.py)."""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

LABELS = {
    "d2r": "IQL + Dream2Reward (normalised)",
    "paper": "IQL + the paper's reward alone (progress_weight=0)",
    "heads": "IQL + the progress heads alone",
    "progress": "IQL + progress regression",
    "sparse": "IQL + sparse success flag",
    "bc": "behaviour cloning, all episodes",
    "d2r-top": "BC on the top 25 % by Dream2Reward",
    "paper-top": "BC on the top 25 % by the paper's reward",
    "heads-top": "BC on the top 25 % by the progress heads",
    "progress-top": "BC on the top 25 % by progress",
    "sparse-top": "BC on the top 25 % by success",
    "success-top": "BC on the top 25 %, successful episodes first (upper bound)",
}
PANELS = (
    ("IQL (TorchRL)", ("d2r", "paper", "heads", "progress", "sparse", "bc")),
    ("filtered BC", ("d2r-top", "paper-top", "heads-top", "progress-top", "sparse-top",
                     "success-top", "bc")),
)  # fmt: skip
STYLES = {"d2r": "-", "paper": (0, (5, 1)), "heads": (0, (1, 1)), "progress": "--"}
STYLES |= {"sparse": "-.", "bc": ":", "success": (0, (3, 1, 1, 1, 1, 1))}
STYLES |= {f"{m}-top": s for m, s in STYLES.items()}
RESAMPLES = 10_000  # bootstrap resamples of the seeds for the mean's interval


def write_report(out: Path) -> None:
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines() if x]
    final = defaultdict(dict)  # (task, method) -> seed -> final success
    curve = defaultdict(lambda: defaultdict(list))  # (task, method) -> step -> [success]
    last = max(r["step"] for r in rows)
    for r in rows:
        curve[r["task"], r["method"]][r["step"]].append(r["success"])
        if r["step"] == last:
            final[r["task"], r["method"]][r["seed"]] = r["success"]
    tasks = sorted({t for t, _ in final})
    methods = [m for m in LABELS if any((t, m) in final for t in tasks)]
    stats = json.loads((out / "data.json").read_text()) if (out / "data.json").exists() else {}
    data = [f"{stats[t]['successful']:.2f} of {stats[t]['episodes']}" for t in tasks if t in stats]
    lines = [
        "Success rate of the learned policies on held-out configurations, mean ± std over "
        f"seeds ({_episodes(rows, last)} evaluation episodes per seed, after {last} gradient "
        "steps); `mean` averages the tasks per seed, with a 95 % bootstrap interval over the "
        "seeds; `per seed` lists those per-seed means.",
        "",
        "| method | " + " | ".join(tasks) + " | mean | per seed |",
        "|---|" + "---|" * (len(tasks) + 2),
    ]
    if len(data) == len(tasks):
        lines.append("| *successful episodes in the data* | " + " | ".join(data) + " | | |")
    for m in methods:
        per_seed = _mean(final, tasks, m)
        cells = [_cell(np.array(list(final[t, m].values()))) for t in tasks]
        cells += [_interval(per_seed), " ".join(f"{v:.2f}" for v in per_seed)]
        lines.append(f"| {LABELS[m]} | " + " | ".join(cells) + " |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    _plot(out / "curves.png", tasks, methods, curve)


def _cell(v: np.ndarray) -> str:
    return f"{v.mean():.2f} ± {v.std():.2f}" if len(v) else ""


def _interval(v: np.ndarray) -> str:
    """Mean [2.5 %, 97.5 %] of the mean over `RESAMPLES` bootstrap resamples of `v`."""
    if not len(v):
        return ""
    rng = np.random.default_rng(0)
    means = v[rng.integers(0, len(v), (RESAMPLES, len(v)))].mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    return f"{v.mean():.2f} [{lo:.2f}, {hi:.2f}]"


def _mean(final, tasks, m) -> np.ndarray:
    """The mean over tasks, per seed (the seeds that ran on every task, in order)."""
    seeds = sorted(set.intersection(*(set(final[t, m]) for t in tasks)))
    return np.array([np.mean([final[t, m][s] for t in tasks]) for s in seeds])


def _episodes(rows, step) -> int:
    return max(r["episodes"] for r in rows if r["step"] == step)


def _plot(path: Path, tasks, methods, curve) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [(name, [m for m in ms if m in methods]) for name, ms in PANELS]
    # plain BC is drawn in both panels as a reference; a panel of BC alone only when that is all
    panels = [(n, ms) for n, ms in panels if any(m != "bc" for m in ms)]
    panels = panels or [("behaviour cloning", ["bc"])]
    fig, axes = plt.subplots(
        len(panels), len(tasks), figsize=(4.2 * len(tasks) + 2.8, 3.4 * len(panels)), squeeze=False
    )
    for row, (name, ms) in zip(axes, panels, strict=True):
        for ax, t in zip(row, tasks, strict=True):
            for m in ms:
                pts = sorted(curve[t, m].items())
                x = [s for s, _ in pts]
                mean = np.array([np.mean(v) for _, v in pts])
                std = np.array([np.std(v) for _, v in pts])
                ax.plot(x, mean, ls=STYLES[m], label=LABELS[m], lw=2)
                ax.fill_between(x, mean - std, mean + std, alpha=0.12)
            ax.set_title(f"{t}: {name}")
            ax.set_xlabel("gradient steps")
            ax.set_ylim(-0.03, 1.03)
            ax.grid(alpha=0.3)
        row[0].set_ylabel("success rate, held-out configs\n(mean ± std over seeds)")
        row[-1].legend(loc="upper left", bbox_to_anchor=(1.02, 1), fontsize=8)  # off the lines
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    write_report(Path(sys.argv[1]))
