"""What filtered BC learns from: the top 25 % of each task's episodes under each reward (the
ranking rule of run.py's X-top methods), with their rollout modes and how many succeeded.

    python examples/offline_rl/top_episodes.py --minari mw-offline --data data/rl-offline \
        --out runs/rl-offline/top_episodes.json

The Minari episodes of a task are in the order of the task's records in DATA/episodes.jsonl
(checked here by each episode's success flag), which is where the modes come from.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from run import TASKS, TOP, load_task, top_episodes


def breakdown(prefix: str, task: str, records: list[dict]) -> dict[str, dict]:
    data = load_task(prefix, task)
    won = np.bincount(data["sparse"].episode, weights=data["sparse"].reward) > 0
    flags = [r["success"] for r in records]
    if len(flags) != len(won) or not np.array_equal(won, flags):
        raise SystemExit(f"{task}: the Minari episodes are not in the order of episodes.jsonl")
    out = {}
    for m in ("d2r", "paper", "heads", "sparse", "success"):
        top = data["success-top"] if m == "success" else top_episodes(data[m], TOP)
        keep = np.unique(top.episode)
        modes = Counter(records[i]["mode"] for i in keep)
        out[m] = {
            "episodes": len(keep),
            "successful": int(sum(flags[i] for i in keep)),
            "modes": dict(modes.most_common()),
        }
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minari", default="mw-offline", help="Minari namespace of the datasets")
    p.add_argument("--data", type=Path, required=True, help="the d2r dataset they were made from")
    p.add_argument("--tasks", default=",".join(TASKS), help="comma-separated Meta-World envs")
    p.add_argument("--out", type=Path, required=True, help="a JSON file")
    args = p.parse_args(argv)
    records = [json.loads(x) for x in (args.data / "episodes.jsonl").read_text().splitlines()]
    result = {}
    for task in args.tasks.split(","):
        result[task] = breakdown(args.minari, task, [r for r in records if r["env"] == task])
        for m, b in result[task].items():
            print(f"{task} {m}-top: {b['successful']}/{b['episodes']} successful, {b['modes']}")
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
