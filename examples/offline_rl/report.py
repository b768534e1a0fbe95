"""OUT/summary.md and OUT/curves.png from OUT/results.jsonl (examples/offline_rl/run.py)."""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

LABELS = {
    "d2r": "IQL + Dream2Reward (normalised)",
    "progress": "IQL + progress regression",
    "sparse": "IQL + sparse success flag",
    "bc": "behaviour cloning",
}
STYLES = {"d2r": "-", "progress": "--", "sparse": "-.", "bc": ":"}


def write_report(out: Path) -> None:
    rows = [json.loads(x) for x in (out / "results.jsonl").read_text().splitlines() if x]
    final = defaultdict(list)  # (task, method) -> final success per seed
    curve = defaultdict(lambda: defaultdict(list))  # (task, method) -> step -> [success]
    last = max(r["step"] for r in rows)
    for r in rows:
        curve[r["task"], r["method"]][r["step"]].append(r["success"])
        if r["step"] == last:
            final[r["task"], r["method"]].append(r["success"])
    tasks = sorted({t for t, _ in final})
    methods = [m for m in LABELS if any((t, m) in final for t in tasks)]
    stats = json.loads((out / "data.json").read_text()) if (out / "data.json").exists() else {}
    lines = [
        "Success rate on held-out configurations, mean ± std over seeds "
        f"({_episodes(rows, last)} evaluation episodes per seed, after {last} gradient steps). "
        "data: the share of the task's training episodes that succeed.",
        "",
        "| task | data | " + " | ".join(LABELS[m] for m in methods) + " |",
        "|---|---|" + "---|" * len(methods),
    ]
    for t in [*tasks, "mean"]:
        s = stats.get(t)
        cells = [f"{s['successful']:.2f} of {s['episodes']}" if s else ""]
        for m in methods:
            v = _per_seed_mean(final, tasks, m) if t == "mean" else np.array(final[t, m])
            cells.append(f"{v.mean():.2f} ± {v.std():.2f} (n={len(v)})" if len(v) else "")
        lines.append(f"| {t} | " + " | ".join(cells) + " |")
    (out / "summary.md").write_text("\n".join(lines) + "\n")
    _plot(out / "curves.png", tasks, methods, curve)


def _per_seed_mean(final, tasks, m) -> np.ndarray:
    """The mean over tasks, per seed (seeds that ran on every task)."""
    per = [final[t, m] for t in tasks]
    n = min(len(x) for x in per)
    return np.mean([x[:n] for x in per], axis=0) if n else np.array([])


def _episodes(rows, step) -> int:
    return max(r["episodes"] for r in rows if r["step"] == step)


def _plot(path: Path, tasks, methods, curve) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.6), squeeze=False)
    for ax, t in zip(axes[0], tasks, strict=True):
        for m in methods:
            pts = sorted(curve[t, m].items())
            if not pts:
                continue
            x = [s for s, _ in pts]
            mean = np.array([np.mean(v) for _, v in pts])
            std = np.array([np.std(v) for _, v in pts])
            ax.plot(x, mean, STYLES[m], label=LABELS[m], lw=2)
            ax.fill_between(x, mean - std, mean + std, alpha=0.12)
        ax.set_title(t)
        ax.set_xlabel("gradient steps")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate, held-out configs\n(mean ± std over seeds)")
    axes[0][-1].legend(loc="lower right", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    write_report(Path(sys.argv[1]))
