"""Where a reward separates success from failure, and where it does not.

Every number here is computed from episode-mean native rewards (one float per episode and
method) and the episodes' records:

- AUC (success vs failure, labels from the environment's flag) pooled, and broken down by
  protocol (`short`: ends after success; `fixed`: a fixed horizon), by failure family (the
  family's episodes against every expert episode of the same protocols), by task and by
  camera (frame rate and size), by viewpoint (the recipe's `viewpoint_kind`: a named camera or
  an orbit distribution, `data.viewpoint`) and by the instruction wordings scored. Post-success
  modes are never pooled: the any-step success convention labels them successful although
  their end is wrong.
- post-success: expert vs post-success rollouts of the same seed (fraction of seeds where the
  expert scores higher, and the pooled AUC) — does undoing a finished task cost reward?
- hold: mean reward of a fixed-horizon expert (finishes, then mostly holds) against a robot
  that keeps moving after success (`disturb_after`) and one that freezes unfinished
  (`stall`, `late_stall`, `idle`).
- direction: AUC of forward against time-reversed expert episodes (short protocol).
"""

from __future__ import annotations

from collections import defaultdict

import numpy as np
from sklearn.metrics import roc_auc_score

from dream2reward.data.rollout_modes import POST_SUCCESS_MODES
from dream2reward.data.viewpoint import recorded_kind

FREEZE_MODES = ("stall", "late_stall", "idle")
# the simulator's own dense reward, a privileged reference row (`runner.evaluate`)
ENV_REWARD = "env reward (privileged)"


def episode_meta(rec) -> dict:
    """mode / protocol / camera / viewpoint of a dataset record (older datasets: from `source`;
    Meta-World datasets from before viewpoints were all rendered from `corner`)."""
    extra = rec.model_extra or {}
    mode = extra.get("mode") or (rec.source.rsplit("/", 1)[-1] if rec.source else "unknown")
    metaworld = (rec.source or "").startswith("metaworld/")
    return {
        "mode": mode,
        "protocol": extra.get("protocol", "short"),
        "camera": extra.get("camera", "dataset"),
        "viewpoint": recorded_kind(extra, rec.source),
        "wording": extra.get("wordings", "canonical" if metaworld else "dataset"),
        "task": rec.task,
        "env": extra.get("env"),
        "seed": rec.id.rsplit("-s", 1)[-1],
    }


def auc(means: np.ndarray, success: np.ndarray) -> float:
    """Success-vs-failure ROC-AUC of episode means; NaN without both classes."""
    if success.all() or not success.any():
        return float("nan")
    return float(roc_auc_score(success, means))


def _groups(meta: list[dict], key: str, idx: np.ndarray) -> dict[str, np.ndarray]:
    out: dict[str, list[int]] = defaultdict(list)
    for i in idx:
        out[meta[i][key]].append(i)
    return {k: np.array(v) for k, v in sorted(out.items())}


def breakdown(means: dict[str, np.ndarray], success: np.ndarray, meta: list[dict]) -> dict:
    """AUC per protocol, family, task and camera for every method (see module docstring)."""
    pooled = np.array([i for i, m in enumerate(meta) if m["mode"] not in POST_SUCCESS_MODES])
    out: dict = {"protocol": {}, "family": {}, "task": {}, "camera": {}, "viewpoint": {}}
    out["wording"] = {}
    for key in ("protocol", "task", "camera", "viewpoint", "wording"):
        for name, idx in _groups(meta, key, pooled).items():
            out[key][name] = {
                "episodes": len(idx),
                "failures": int((~success[idx]).sum()),
                **{m: auc(x[idx], success[idx]) for m, x in means.items()},
            }
    experts = [i for i in pooled if meta[i]["mode"] == "expert"]
    for fam, idx in _groups(meta, "mode", pooled).items():
        if fam == "expert":
            continue
        protos = {meta[i]["protocol"] for i in idx}
        ref = [i for i in experts if meta[i]["protocol"] in protos]
        both = np.array(ref + list(idx))
        out["family"][fam] = {
            "episodes": len(idx),
            "failures": int((~success[idx]).sum()),
            **{m: auc(x[both], success[both]) for m, x in means.items()},
        }
    return out


def post_success(means: dict[str, np.ndarray], meta: list[dict]) -> dict:
    """Expert vs post-success rollouts of the same (task, seed, protocol)."""
    key = lambda m: (m["task"], m["seed"], m["protocol"])  # noqa: E731
    expert = {key(m): i for i, m in enumerate(meta) if m["mode"] == "expert"}
    out = {}
    for mode in POST_SUCCESS_MODES:
        pairs = [
            (expert[key(m)], i)
            for i, m in enumerate(meta)
            if m["mode"] == mode and key(m) in expert
        ]
        if not pairs:
            continue
        e, p = np.array(pairs).T
        out[mode] = {
            "pairs": len(pairs),
            **{
                name: {
                    "expert_higher": float(np.mean(x[e] > x[p])),
                    "auc": auc(
                        np.concatenate([x[e], x[p]]),
                        np.r_[np.ones(len(e)), np.zeros(len(p))].astype(bool),
                    ),
                    "mean_expert": float(x[e].mean()),
                    "mean_post_success": float(x[p].mean()),
                }
                for name, x in means.items()
            },
        }
    return out


def hold(means: np.ndarray, success: np.ndarray, meta: list[dict]) -> dict:
    """Mean episode reward (fixed protocol) of finish-and-hold, keep-moving, freeze-unfinished."""
    fixed = [i for i, m in enumerate(meta) if m["protocol"] == "fixed"]
    sel = {
        "expert (finishes, holds)": [i for i in fixed if meta[i]["mode"] == "expert"],
        "disturb_after (finishes, keeps moving)": [
            i for i in fixed if meta[i]["mode"] == "disturb_after"
        ],
        "freeze unfinished (stall, late_stall, idle)": [
            i for i in fixed if meta[i]["mode"] in FREEZE_MODES and not success[i]
        ],
    }
    return {k: (float(means[v].mean()) if v else float("nan")) for k, v in sel.items()}


def direction(forward: dict[str, list[float]], reversed_: dict[str, list[float]]) -> dict:
    """AUC of forward vs time-reversed expert episodes, per method."""
    out = {}
    for name in forward:
        f, r = np.array(forward[name]), np.array(reversed_[name])
        if len(f):
            labels = np.r_[np.ones(len(f)), np.zeros(len(r))].astype(bool)
            out[name] = {
                "episodes": len(f),
                "auc": auc(np.concatenate([f, r]), labels),
                "mean_forward": float(f.mean()),
                "mean_reversed": float(r.mean()),
            }
    return out
