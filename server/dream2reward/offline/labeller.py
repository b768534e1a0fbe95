"""What labelled a `d2r label` OUT directory: OUT/labeller.json.

A rerun resumes (it skips the episodes OUT/index.jsonl already has), so a rerun with another
checkpoint, other inference settings or other step-reward settings would write one index
that mixes two rewards, or, after an upgrade of the default model, label nothing and keep the
old model's rewards. `claim` records the labeller on the first run and refuses any other one
after it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from dream2reward.foundations.errors import DataError
from dream2reward_client.step_reward import RewardSettings

MANIFEST = "labeller.json"


def labeller(checkpoint: Path, inference: dict, settings: RewardSettings) -> dict:
    """The checkpoint's identity (every file under it, hashed), the inference overrides (`--set`)
    and the per-env-step reward settings: what decides the labels."""
    h = hashlib.sha256()
    for f in sorted(p for p in Path(checkpoint).rglob("*") if p.is_file()):
        h.update(f.relative_to(checkpoint).as_posix().encode() + b"\0" + f.read_bytes())
    return {
        "checkpoint": str(checkpoint),
        "checkpoint_sha256": h.hexdigest()[:16],
        "inference": {k: inference[k] for k in sorted(inference)},
        "step_reward": dataclasses.asdict(settings),
    }


def claim(out: Path, who: dict, index: str) -> None:
    """Record `who` in OUT/labeller.json, or check it against the one recorded: DataError if OUT
    was labelled by another checkpoint or settings (compared by content, not by path), or holds
    labels (OUT/`index`) with no record of who made them. Before the first label is written
    (a first run that failed) the record is replaced."""
    who = json.loads(json.dumps(who))  # compared as it reads back from the file
    out, f = Path(out), Path(out) / MANIFEST
    fix = "pass a new --out, or delete it to label again"
    labelled = (out / index).is_file() and bool((out / index).read_text().strip())
    if f.is_file() and labelled:
        had = json.loads(f.read_text())
        what = [
            k for k in ("checkpoint_sha256", "inference", "step_reward") if had.get(k) != who[k]
        ]
        if what:
            diff = "; ".join(f"{k}: {had.get(k)} there, {who[k]} now" for k in what)
            raise DataError(
                out,
                f"labelled by {had.get('checkpoint')}, and this run differs ({diff}), "
                f"so resuming would mix two rewards in one index; {fix}",
            )
        return
    if labelled:
        raise DataError(
            out,
            f"holds labels but no {MANIFEST} saying which checkpoint and settings made "
            f"them (labelled by an older d2r), so resuming could mix two rewards; {fix}",
        )
    out.mkdir(parents=True, exist_ok=True)
    f.write_text(json.dumps(who, indent=1) + "\n")
