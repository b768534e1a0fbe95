"""What labelled a `d2r label` OUT directory: OUT/labeller.json.

A rerun resumes (it skips the episodes OUT/index.jsonl already has), so a rerun with another
checkpoint, other inference settings or other step-reward settings would write one index
that mixes two rewards, or, after an upgrade of the default model, label nothing and keep the
old model's rewards. `claim`, called by the one resume rule (`offline.labeling.pending`, shared
by the single-process and the Ray path), records the labeller on the first run and refuses any
other one after it. With `--ray` the checkpoint is the one the driver resolves (no `--model`:
the driver's embedded default; every node should run the same release).
"""

from __future__ import annotations

import json
from pathlib import Path

from dream2reward import __version__
from dream2reward.baselines import scorer_digest
from dream2reward.foundations.errors import DataError
from dream2reward_client.step_reward import RewardSettings

MANIFEST = "labeller.json"
# the record's layout, raised when a field is added or changes meaning, so a record of another
# release is told apart by it (the records before it, which held no number, are refused too)
FORMAT = 3  # 3: the intra-op thread count (part of the numerics) is recorded
FIX = "pass a new --out, or delete OUT to label again"
# the RewardSettings an offline label depends on (mode, scale and the view check are the
# online wrappers')
STEP_REWARD = ("use", "between", "not_ready_reward")


def labeller(
    checkpoint: Path | None, inference: dict, settings: RewardSettings, threads: int | None
) -> dict:
    """What decides the labels: the checkpoint (its digest, as in ModelInfo.model_version: a
    copy is the same checkpoint, a recalibrated or upgraded one is not; None for a model not
    loaded from a directory, which nothing can resume), the inference settings in effect (the
    model's, with `--set` applied), the intra-op thread count (rewards are bitwise reproducible
    for a given count; None for a baseline, which does not pin one), the per-env-step reward
    settings and the dream2reward release (the reward's code)."""
    return {
        "format": FORMAT,
        "checkpoint": None if checkpoint is None else str(checkpoint),
        "digest": None if checkpoint is None else scorer_digest(checkpoint),
        "inference": {k: inference[k] for k in sorted(inference)},
        "threads": threads,
        "step_reward": {k: getattr(settings, k) for k in STEP_REWARD},
        "dream2reward": __version__,
    }


def planned(
    model: str | Path | None, inference: dict, settings: RewardSettings, threads: int
) -> dict:
    """The record of the checkpoint a labelling run is about to load (None: the embedded
    default), read from its files without loading its encoders, so a resume that would be
    refused is refused before the model loads; the same record `labeller` makes of it loaded."""
    from dream2reward.baselines import is_baseline, refuse_inference
    from dream2reward.model.checkpoint import inference_config, read_config

    path = _checkpoint(model)
    if is_baseline(path):
        refuse_inference(path, inference)
        return labeller(path, {}, settings, None)
    config = inference_config(read_config(path)[0], inference)
    return labeller(path, config.inference_settings(), settings, threads)


def overridden(model: str | Path | None, inference: dict) -> list[str]:
    """The inference settings `inference` changes in the checkpoint at `model` (read from its
    files; a baseline has none): those its calibration was not made under."""
    from dream2reward.baselines import is_baseline
    from dream2reward.model.checkpoint import inference_config, read_config

    path = _checkpoint(model)
    if is_baseline(path):
        return []
    saved = read_config(path)[0]
    return saved.changed_settings(inference_config(saved, inference))


def stale(model: str | Path | None) -> str | None:
    """Why the calibration of the checkpoint at `model` does not hold for its own raw reward
    (model.reward_identity.stale), read from its files; None where it holds or for a
    baseline, which has none."""
    from dream2reward.baselines import is_baseline
    from dream2reward.model import reward_identity
    from dream2reward.model.calibration import Calibration
    from dream2reward.model.checkpoint import CALIBRATION, read_config

    path = _checkpoint(model)
    if is_baseline(path):
        return None
    return reward_identity.stale(path, Calibration.load(path / CALIBRATION), read_config(path)[0])


def _checkpoint(model: str | Path | None) -> Path:
    from dream2reward.model.reward_model import default_model_path

    return Path(model).resolve() if model is not None else default_model_path()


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
            if had.get("format") != FORMAT:
                raise DataError(
                    f,
                    f"in another record format ({had.get('format', 'unnumbered')}; this d2r writes "
                    f"{FORMAT}): written by another d2r release; {FIX}",
                )
            diff = differences(had, who)
        except (ValueError, AttributeError, KeyError, TypeError):
            raise DataError(f, f"unreadable (not what this d2r label writes); {FIX}") from None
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
    """What differs between two records, in words: the checkpoint, each setting, then the
    release. A model with no digest (not loaded from a directory) differs from every record."""
    out = []
    if now["digest"] is None or had["digest"] is None:
        out.append("a model not loaded from a checkpoint directory cannot be identified")
    elif had["digest"] != now["digest"]:
        out.append(
            f"checkpoint {had['checkpoint']} (digest {had['digest']}) there, "
            f"{now['checkpoint']} (digest {now['digest']}) now"
        )
    if had["threads"] != now["threads"]:
        out.append(f"threads: {had['threads']} there, {now['threads']} now")
    for group in ("inference", "step_reward"):
        a, b = had[group], now[group]
        for k in sorted(set(a) | set(b)):
            if a.get(k) != b.get(k):
                out.append(f"{group} {k}: {a.get(k, 'unset')} there, {b.get(k, 'unset')} now")
    if had["dream2reward"] != now["dream2reward"]:
        out.append(f"dream2reward {had['dream2reward']} there, {now['dream2reward']} now")
    return out
