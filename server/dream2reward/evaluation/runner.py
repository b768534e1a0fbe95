"""`d2r eval`: score a labelled dataset with Dream2Reward, its ablations and baselines, and
compute every metric of the paper's diagnostics on the same episodes.

Methods (all from the same frozen encoders):
    Dream2Reward        r^raw of the model
    angle-only          a_t of the same run (magnitude term removed)
    magnitude-only      r^mag_t of the same run (angular term removed)
    no-language         r^raw of a model trained with --no-language (if given)
    denoising-energy    the same field, reward = -flow-matching loss (control)
    <baselines>         progress regression / goal similarity (if given)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from scipy.stats import mannwhitneyu, wilcoxon

from dream2reward.baselines import load_scorer
from dream2reward.data.dataset import Dataset
from dream2reward.errors import DataError
from dream2reward.evaluation import metrics as M
from dream2reward.evaluation.energy import denoising_energy
from dream2reward.model.reward_model import EpisodeInput, RewardModel


def evaluate(
    model_path, data, out, baselines=(), no_language=None, chunk: int = 8, progress: bool = True
) -> dict:
    from tqdm import tqdm

    ds, out = Dataset(data), Path(out)
    unlabeled = [r.id for r in ds if r.success is None]
    if unlabeled:
        raise DataError(
            ds.root,
            f"{len(unlabeled)} episodes have no success label (e.g. "
            f"{unlabeled[:3]}); evaluation needs labelled episodes",
        )
    recs = list(ds)
    success = np.array([bool(r.success) for r in recs])
    if success.all() or not success.any():
        raise DataError(ds.root, "evaluation needs both successful and failed episodes")
    task = [r.task for r in recs]
    tasks = sorted(set(task))
    wrong_of = {t: tasks[(i + 1) % len(tasks)] for i, t in enumerate(tasks)}
    model = RewardModel.load(model_path)
    extra = {}
    if no_language is not None:
        extra["no-language"] = RewardModel.load(no_language)
    for p in baselines:
        sc = load_scorer(p)
        extra[sc.name] = sc
    keys = ("Dream2Reward", "angle-only", "magnitude-only", "denoising-energy", *extra)
    streams: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    comp = {"raw": [], "angular": [], "abs_log_ratio": []}
    wrong = {"raw": [], "angular": [], "abs_log_ratio": []}
    examples: dict[str, dict] = {}
    bar = tqdm(total=len(recs), desc="eval", unit="ep", disable=not progress)
    for b in range(0, len(recs), chunk):
        eps = [ds.load(r) for r in recs[b : b + chunk]]
        inputs = [EpisodeInput(e.frames, e.task, timestamps=e.timestamps) for e in eps]
        full = model.score_episodes(inputs)
        for s in full:
            v = s.valid
            streams["Dream2Reward"].append(s.raw[v])
            streams["angle-only"].append(s.angular[v])
            streams["magnitude-only"].append(s.magnitude[v])
            comp["raw"].append(s.raw[v].mean())
            comp["angular"].append(s.angular[v].mean())
            comp["abs_log_ratio"].append(np.abs(s.log_ratio[v]).mean())
        for s in denoising_energy(model, inputs):
            streams["denoising-energy"].append(s.raw[s.valid])
        for name, sc in extra.items():
            for s in sc.score_episodes(inputs):
                streams[name].append(s.raw[s.valid])
        ok = [i for i, e in enumerate(eps) if e.success]
        if ok:  # the same successful clips under a mismatched instruction
            mism = model.score_episodes(
                [
                    EpisodeInput(eps[i].frames, wrong_of[eps[i].task], timestamps=eps[i].timestamps)
                    for i in ok
                ]
            )
            for i, s in zip(ok, mism, strict=True):
                v = s.valid
                wrong["raw"].append((b + i, s.raw[v].mean()))
                wrong["angular"].append((b + i, s.angular[v].mean()))
                wrong["abs_log_ratio"].append((b + i, np.abs(s.log_ratio[v]).mean()))
        for i, e in enumerate(eps):
            key = "success" if e.success else "failure"
            if key not in examples or (e.source.endswith("/stall") and key == "failure"):
                examples[key] = {"index": b + i, "id": e.id, "task": e.task}
        bar.update(len(eps))
    bar.close()

    results = {
        "dataset": str(ds.root),
        "episodes": len(recs),
        "successes": int(success.sum()),
        "failures": int((~success).sum()),
        "tasks": len(tasks),
        "methods": {},
    }
    for name, st in streams.items():
        results["methods"][name] = {
            "auc": M.failure_auc(st, success),
            "macro_auc": M.macro_failure_auc(st, success, task),
            "gap": M.success_failure_gap(st, success),
            "mean_success": float(
                np.mean([s.mean() for s, ok in zip(st, success, strict=True) if ok])
            ),
            "mean_failure": float(
                np.mean([s.mean() for s, ok in zip(st, success, strict=True) if not ok])
            ),
            **M.signal_quality(st, success, task),
            **M.credit_statistics(st, success, task),
        }
    results["mechanism"] = _mechanism(comp, wrong, success)
    results["examples"] = examples
    out.mkdir(parents=True, exist_ok=True)
    from dream2reward.evaluation.report import write_report

    write_report(out, results, streams, success, comp, wrong)
    return results


def _mechanism(comp, wrong, success) -> dict:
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
