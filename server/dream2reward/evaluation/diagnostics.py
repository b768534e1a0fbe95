"""What `d2r eval` reports beside the AUCs: the log ρ distribution of successful transitions,
the success / failure / wrong-language means of each component (with their tests), and the
pair of episodes the trace plot shows."""

from __future__ import annotations

import numpy as np
from scipy.stats import mannwhitneyu, wilcoxon


def log_ratio_stats(log_ratio: dict[str, list[np.ndarray]]) -> dict:
    """|log ρ| of successful expert transitions, per protocol and pooled (aim: median < 0.5)."""
    out = {}
    groups = {**log_ratio, "all": [x for v in log_ratio.values() for x in v]}
    for name, arrs in groups.items():
        if arrs:
            x = np.abs(np.concatenate(arrs))
            signed = np.concatenate(arrs)
            out[name] = {
                "transitions": len(x),
                "median_abs": float(np.median(x)),
                "p90_abs": float(np.percentile(x, 90)),
                "median_signed": float(np.median(signed)),
            }
    return out


def pick_examples(examples, recs, meta, success, pooled) -> None:
    """A success and a failure of the same task and protocol for the trace plot (a stall when
    there is one: the clearest picture of a reward that drops)."""
    for prefer in ("late_stall", "stall", None):
        for i, m in enumerate(meta):
            if not pooled[i] or success[i] or (prefer and m["mode"] != prefer):
                continue
            twin = [
                j
                for j, n in enumerate(meta)
                if success[j]
                and n["mode"] == "expert"
                and (n["task"], n["seed"], n["protocol"]) == (m["task"], m["seed"], m["protocol"])
            ]
            if twin:
                pos = {int(k): n for n, k in enumerate(np.flatnonzero(pooled))}
                for key, k in (("success", twin[0]), ("failure", i)):
                    examples[key] = {"index": pos[k], "id": recs[k].id, "task": recs[k].task}
                return


def mechanism(comp, wrong, success) -> dict:
    out = {}
    for k in ("raw", "angular", "abs_log_ratio"):
        x = np.array(comp[k])
        idx = [i for i, _ in wrong[k]]
        paired_c, paired_w = x[idx], np.array([w for _, w in wrong[k]])
        entry = {
            "success": float(x[success].mean()),
            "failure": float(x[~success].mean()),
            "wrong_language": float(paired_w.mean()) if len(paired_w) else float("nan"),
        }
        if len(paired_c) > 1 and np.any(paired_c != paired_w):
            entry["wilcoxon_p"] = float(wilcoxon(paired_c, paired_w).pvalue)
        entry["mannwhitney_p"] = float(mannwhitneyu(x[success], x[~success]).pvalue)
        out[k] = entry
    return out
