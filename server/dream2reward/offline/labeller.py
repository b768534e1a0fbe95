"""What labelled a `d2r label` OUT directory: OUT/labeller.json.

A rerun resumes (it skips the episodes OUT/index.jsonl already has), so a rerun with another
checkpoint, other inference settings or other step-reward settings would write one index
that mixes two rewards, or, after an upgrade of the default model, label nothing and keep the
old model's rewards. `claim` records the labeller on the first run and refuses any other one
after it. The checkpoint is the one this process resolves (with `--ray` and no `--model`, the
driver's embedded default: every node should run the same release).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

from dream2reward.foundations.errors import DataError
from dream2reward_client.step_reward import RewardSettings

MANIFEST = "labeller.json"
FIX = "pass a new --out, or delete OUT to label again"


def labeller(checkpoint: Path, inference: dict, settings: RewardSettings) -> dict:
    """The checkpoint's identity (its files' bytes, hashed: a copy is the same checkpoint, a
    recalibrated or upgraded one is not), the inference overrides (`--set`) and the per-env-step
    reward settings: what decides the labels."""
    h = hashlib.sha256()
    for f in sorted(p for p in Path(checkpoint).iterdir() if p.is_file() and p.name[0] != "."):
        h.update(f.name.encode() + b"\0")
        with f.open("rb") as fh:
            while chunk := fh.read(1 << 20):
                h.update(chunk)
    return {
        "checkpoint": str(checkpoint),
        "checkpoint_sha256": h.hexdigest()[:16],
        "inference": {k: inference[k] for k in sorted(inference)},
        "step_reward": dataclasses.asdict(settings),
    }


def claim(out: Path, who: dict, index: str) -> None:
    """Record `who` in OUT/labeller.json, or check it against the one recorded: DataError if OUT
    was labelled by another checkpoint or settings, or holds labels (OUT/`index`) with no
    record of who made them. Before the first label is written (a first run that failed) the
    record is replaced."""
    who = json.loads(json.dumps(who))  # compared as it reads back from the file
    out, f = Path(out), Path(out) / MANIFEST
    labelled = (out / index).is_file() and bool((out / index).read_text().strip())
    if labelled and not f.is_file():
        raise DataError(
            out,
            f"holds labels but no {MANIFEST} saying which checkpoint and settings made "
            f"them (labelled by an older d2r), so resuming could mix two rewards; {FIX}",
        )
    if labelled:
        try:
            had = json.loads(f.read_text())
            diff = differences(had, who)
        except (ValueError, AttributeError, KeyError, TypeError):
            raise DataError(f, f"unreadable (not what d2r label writes); {FIX}") from None
        if diff:
            raise DataError(
                out,
                f"labelled by another labeller ({'; '.join(diff)}), so resuming would mix "
                f"two rewards in one index; {FIX}",
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    f.write_text(json.dumps(who, indent=1) + "\n")


def differences(had: dict, now: dict) -> list[str]:
    """What differs between two records, in words: the checkpoint, then each setting."""
    out = []
    if had["checkpoint_sha256"] != now["checkpoint_sha256"]:
        out.append(
            f"checkpoint {had['checkpoint']} (content {had['checkpoint_sha256']}) there, "
            f"{now['checkpoint']} (content {now['checkpoint_sha256']}) now"
        )
    for group in ("inference", "step_reward"):
        a, b = had[group], now[group]
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                out.append(f"{group} {k}: {a.get(k, 'unset')} there, {b.get(k, 'unset')} now")
    return out
