"""What a checkpoint's raw reward is made of, as its calibration records it.

A calibration (model.calibration) holds for the raw reward it was estimated on only. `d2r
calibrate` records `measured(path)` beside the statistics: a sha256 of the weights, one of the
progress head's files (None: no head) and the config (encoders, grid, field, inference
settings; not the encoders' local paths or the model's name). `stale` compares a checkpoint
with what its calibration recorded and says what changed: a new `progress/` (e.g. from `d2r
mix-heads`), other weights, a setting edited in config.json. A head is compared even where
progress_weight is 0 (the safe side). A config recorded by an older release is read through
ModelConfig.from_dict, so a setting added since with its default changes nothing.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dream2reward.model.calibration import Calibration
from dream2reward.model.checkpoint import CALIBRATION, WEIGHTS, digest, head_files, read_config
from dream2reward.model.config import ModelConfig

# config entries that do not decide the reward: where a plug-in encoder was read from, and
# the file format's own version
NOT_THE_REWARD = ("format_version", "vision.path", "language.path")


def measured(path: str | Path, config: ModelConfig | None = None) -> dict[str, Any]:
    """What decides the raw reward of the checkpoint at `path` (`config`: its saved config,
    default read from config.json): {"weights", "progress", "config"}."""
    path = Path(path)
    config = config if config is not None else read_config(path)[0]
    head = head_files(path)
    return {
        "weights": digest(path, (WEIGHTS,)),
        "progress": digest(path, head) if head else None,
        "config": config.to_dict(),
    }


def stale(path: str | Path, cal: Calibration, config: ModelConfig) -> str | None:
    """Why calibration `cal` does not hold for the checkpoint at `path` with saved config
    `config` (a sentence naming what changed and what to run), or None where it holds, has no
    statistics, or records nothing (a calibration.json of the first format cannot be checked
    and is taken as it is)."""
    if cal.measured is None or not cal.stats:
        return None
    was, now = cal.measured, measured(path, config)
    changed = [what for what in ("weights", "progress") if was.get(what) != now[what]]
    changed = [{"weights": "its weights", "progress": "its progress head"}[c] for c in changed]
    keys = _changed_config(was.get("config"), config)
    if keys:
        changed.append("config.json's " + ", ".join(keys))
    if not changed:
        return None
    return (
        f"{Path(path) / CALIBRATION} was estimated on another raw reward ({' and '.join(changed)} "
        "changed since `d2r calibrate`), so normalized rewards are undefined; run "
        f"`d2r calibrate --model {path} --data ...` on it"
    )


def _changed_config(was: Any, config: ModelConfig) -> list[str]:
    """The config entries (dotted, e.g. reward.eps_num) that differ from a recorded config, read
    as this release reads it; ["config"] for one it cannot read."""
    try:
        then = _flat(ModelConfig.from_dict(was).to_dict())
    except Exception:
        return ["config"]
    now = _flat(config.to_dict())
    keys = sorted(set(then) | set(now))
    return [k for k in keys if k not in NOT_THE_REWARD and then.get(k) != now.get(k)]


def _flat(d: dict, prefix: str = "") -> dict[str, Any]:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v and k != "options":
            out |= _flat(v, f"{prefix}{k}.")
        else:
            out[f"{prefix}{k}"] = v
    return out
