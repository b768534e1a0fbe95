"""The online SAC table and curves from a folder of runs (one sub-folder per task, reward, seed,
each written by run.py): RUNS/summary.md and RUNS/curves.png.

    python examples/online_sac/report.py runs/sac
    python examples/online_sac/report.py runs/sac --publish docs/rl/online-v8   # to commit

`--publish DIR` copies each run's summary.json, episodes.jsonl (up to its last checkpoint) and
curve.png, never its checkpoint, to DIR/runs/NAME, and writes the table and curves to DIR.

The table is each run's final block (the last share of its env steps, as run.py's summary has
it), never its best: per task and reward, the mean over seeds and every seed's value.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from episodes import read_episodes, success_curve, truncate_episodes

# (reward, fast render): the row's label
LABELS = {
    ("d2r", False): "SAC + Dream2Reward (served)",
    ("d2r", True): "SAC + Dream2Reward (served), fast render",
    ("sparse", False): "SAC + success flag (sparse)",
    ("shaped", False): "SAC + Meta-World's shaped reward (reference)",
}


def kind(run: dict) -> tuple[str, bool]:
    return run["reward"], bool(run.get("fast_render", False))


def steps(run: dict) -> str:
    """`100k`, or `12k of 100k` for a run still going (its summary is its last checkpoint's)."""
    done, target = run["env_steps"], run.get("target_steps", run["env_steps"])
    return f"{done / 1000:g}k" + (f" of {target / 1000:g}k" if done < target else "")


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
    for key, label in LABELS.items():
        cells = []
        for task in tasks:
            mine = sorted(
                (r for r in runs if r["task"] == task and kind(r) == key),
                key=lambda r: r["seed"],
            )
            if not mine:
                cells.append("—")
                continue
            values = [r["final_success"] for r in mine]
            seeds = " ".join(f"{v:.2f}" for v in values)
            at = "/".join(sorted({steps(r) for r in mine}))
            cells.append(f"{np.mean(values):.2f} ({seeds}; {at})")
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
        for k, (key, label) in enumerate(LABELS.items()):
            mine = [r for r in runs if r["task"] == task and kind(r) == key]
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
    p.add_argument("--publish", type=Path, help="copy the runs' logs here, and write here")
    args = p.parse_args(argv)
    runs = load(args.runs)
    if not runs:
        raise SystemExit(f"{args.runs}: no */summary.json; run examples/online_sac/run.py first")
    out = args.runs
    if args.publish:
        for f in sorted(args.runs.glob("*/summary.json")):
            dst = args.publish / "runs" / f.parent.name
            dst.mkdir(parents=True, exist_ok=True)
            for name in ("summary.json", "episodes.jsonl", "curve.png"):
                if (f.parent / name).exists():
                    shutil.copy2(f.parent / name, dst / name)
            # a run still going: only the episodes of its last checkpoint, as its summary
            truncate_episodes(dst / "episodes.jsonl", json.loads(f.read_text())["env_steps"])
        out, runs = args.publish, load(args.publish / "runs")
    text = (
        "Final-block success rate (mean over seeds; each seed; env steps: `12k of 100k` is a "
        "run still going, as of its last checkpoint)\n\n" + table(runs)
    )
    (out / "summary.md").write_text(text)
    plot(runs, out / "curves.png")
    print(text, end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
