"""The online SAC table and curves from a folder of runs (one sub-folder per task, reward, seed,
each written by run.py): RUNS/summary.md and RUNS/curves.png.

    python examples/online_sac/report.py runs/sac

The table is each run's final block (the last share of its env steps, as run.py's summary has
it), never its best: per task and reward, the mean over seeds and every seed's value.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from episodes import read_episodes, success_curve

LABELS = {
    "d2r": "SAC + Dream2Reward (served)",
    "sparse": "SAC + success flag (sparse)",
    "shaped": "SAC + Meta-World's shaped reward (reference)",
}


def load(runs: Path) -> list[dict]:
    out = []
    for f in sorted(runs.glob("*/summary.json")):
        s = json.loads(f.read_text())
        out.append({**s, "rows": read_episodes(f.parent / "episodes.jsonl")})
    return out


def table(runs: list[dict]) -> str:
    tasks = sorted({r["task"] for r in runs})
    head = "| reward | " + " | ".join(tasks) + " |"
    lines = [head, "|" + " --- |" * (len(tasks) + 1)]
    for reward, label in LABELS.items():
        cells = []
        for task in tasks:
            mine = sorted(
                (r for r in runs if r["task"] == task and r["reward"] == reward),
                key=lambda r: r["seed"],
            )
            if not mine:
                cells.append("—")
                continue
            values = [r["final_success"] for r in mine]
            seeds = " ".join(f"{v:.2f}" for v in values)
            steps = "/".join(sorted({f"{r['env_steps'] / 1000:g}k" for r in mine}))
            cells.append(f"{np.mean(values):.2f} ({seeds}; {steps})")
        if any(c != "—" for c in cells):
            lines.append(f"| {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(runs: list[dict], out: Path, blocks: int = 10) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = sorted({r["task"] for r in runs})
    fig, axes = plt.subplots(1, len(tasks), figsize=(4.2 * len(tasks), 3.4), squeeze=False)
    for ax, task in zip(axes[0], tasks, strict=True):
        for k, (reward, label) in enumerate(LABELS.items()):
            mine = [r for r in runs if r["task"] == task and r["reward"] == reward]
            for r in mine:
                block = max(1, r["env_steps"] // blocks)
                x, y = success_curve(r["rows"], block, r["env_steps"])
                ax.plot(x, y, color=f"C{k}", alpha=0.8, label=label if r is mine[0] else None)
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.set_ylim(-0.03, 1.03)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("success rate (episodes in each block)")
    axes[0][0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("runs", type=Path, help="a folder of run folders (each with summary.json)")
    args = p.parse_args(argv)
    runs = load(args.runs)
    if not runs:
        raise SystemExit(f"{args.runs}: no */summary.json; run examples/online_sac/run.py first")
    text = "Final-block success rate (mean over seeds; each seed; env steps)\n\n" + table(runs)
    (args.runs / "summary.md").write_text(text)
    plot(runs, args.runs / "curves.png")
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
