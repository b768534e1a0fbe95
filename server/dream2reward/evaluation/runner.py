"""`d2r eval`: score a labelled dataset with Dream2Reward, its ablations and baselines, and
compute every metric of the paper's diagnostics on the same episodes.

Methods (all from the same frozen encoders):
    Dream2Reward        r^raw of the model
    angle-only          a_t of the same run (magnitude term removed)
    magnitude-only      r^mag_t of the same run (angular term removed)
    progress head       p_t of the same run, alone (a model with a progress head, whose
                        Dream2Reward row is r_t + w·p_t)
    angle-only + w·progress  a_t + w·p_t of the same run: the angle-only ablation of such a
                        model (its angle-only row is a_t alone)
    paper's reward (w=0)  r_t alone, the alignment reward without the progress term, of a
                        model with a progress head (its Dream2Reward row is r_t + w·p_t)
    no-language         r^raw of a model trained with --no-language (if given)
    denoising-energy    the same field, reward = -flow-matching loss (control)
    <baselines>         progress regression / goal similarity (if given)
    Dream2Reward + w·progress  r^raw_t + w·p_t on the same steps (`with_progress`), with p_t
                        the progress baseline's (if `progress_weight` is given)
    env reward (privileged)  the reward the environment recorded with each step, when every
                        episode has one (Meta-World: its hand-shaped dense reward, computed
                        from the true state; robomimic / LIBERO files: their sparse success
                        reward): a reference, not a method; it sees what frames cannot
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from dream2reward.baselines import load_scorer
from dream2reward.data import provenance
from dream2reward.data.dataset import Dataset
from dream2reward.data.rollout_modes import POST_SUCCESS_MODES
from dream2reward.data.viewpoint import trained_viewpoints
from dream2reward.evaluation import metrics as M
from dream2reward.evaluation.breakdown import (
    ENV_REWARD,
    breakdown,
    direction,
    episode_meta,
    hold,
    post_success,
)
from dream2reward.evaluation.diagnostics import log_ratio_stats, mechanism, pick_examples
from dream2reward.evaluation.energy import denoising_energy
from dream2reward.evaluation.instructions import Instructions
from dream2reward.evaluation.interval import auc_intervals
from dream2reward.foundations.errors import DataError, InputError
from dream2reward.model.reward import with_progress
from dream2reward.model.reward_model import EpisodeInput, RewardModel

ANGLE_PROGRESS = "angle-only + w·progress"
PAPER = "paper's reward (w=0)"


def evaluate(
    model_path,
    data,
    out,
    baselines=(),
    no_language=None,
    chunk: int = 8,
    progress: bool = True,
    quick: bool = False,
    inference: dict | None = None,
    progress_weight: float | None = None,
    instructions: str | None = None,
) -> dict:
    """Score every episode of `data` and write the report to `out`. `quick` skips the
    denoising-energy control and the wrong-language pass (baselines given still run);
    `inference` overrides inference-only settings of the checkpoint (RewardModel.load);
    `progress_weight` w adds the row r^raw + w·p of the one progress baseline given;
    `instructions` (a split of `data.wordings`) scores each Meta-World episode under one of its
    task's wordings of that split instead of the text it was recorded with (`Instructions`)."""
    from tqdm import tqdm

    ds, out = Dataset(data), Path(out)
    rendered_by = provenance.read(ds.root)  # before any scoring: a bad file fails fast
    unlabeled = [r.id for r in ds if r.success is None]
    if unlabeled:
        raise DataError(
            ds.root,
            f"{len(unlabeled)} episodes have no success label (e.g. {unlabeled[:3]}); "
            "evaluation reads each episode's `success` from episodes.jsonl: import labelled "
            "folders with `d2r data folder SRC --out DIR --task T --success true` (and again "
            'with --success false for the failures), or add "success": true/false to each line',
        )
    recs = list(ds)
    meta = [episode_meta(r) for r in recs]
    if instructions is not None:
        recs = Instructions(instructions).apply(recs, meta)
        meta = [episode_meta(r) for r in recs]
    success = np.array([bool(r.success) for r in recs])
    pooled = np.array([m["mode"] not in POST_SUCCESS_MODES for m in meta])
    if success[pooled].all() or not success[pooled].any():
        raise DataError(ds.root, "evaluation needs both successful and failed episodes")
    task = [r.task for r in recs]
    tasks = sorted(set(task))
    wrong_of = {t: tasks[(i + 1) % len(tasks)] for i, t in enumerate(tasks)}
    model = RewardModel.load(model_path, inference=inference)
    extra = {}
    if no_language is not None:
        extra["no-language"] = RewardModel.load(no_language, inference=inference)
    for p in baselines:
        sc = load_scorer(p)
        extra[sc.name] = sc
    combined = None
    if progress_weight is not None:
        kinds = [sc for sc in extra.values() if getattr(sc, "kind", None) == "progress"]
        if model.config.progress_weight:
            raise InputError(
                f"--progress-weight adds a baseline's progress to a reward that has its own "
                f"(this model's progress_weight is {model.config.progress_weight:g}); add "
                f"--set progress_weight=0 to combine the baseline with the alignment reward alone"
            )
        if len(kinds) != 1 or not np.isfinite(progress_weight):
            raise InputError(
                f"--progress-weight {progress_weight} needs a finite weight and exactly one "
                f"progress baseline (--baseline, a `d2r train-baseline --kind progress` "
                f"checkpoint); {len(kinds)} given"
            )
        combined = (f"Dream2Reward + {progress_weight:g}·progress", kinds[0].name)
    env_reward = all(r.env_steps for r in recs)  # and every episode's steps carry rewards
    keys = (
        "Dream2Reward",
        "angle-only",
        "magnitude-only",
        *(("progress head", ANGLE_PROGRESS, PAPER) if model.engine.progress_history else ()),
        *(() if quick else ("denoising-energy",)),
        *extra,
        *((combined[0],) if combined else ()),
        *((ENV_REWARD,) if env_reward else ()),
    )
    streams: dict[str, list[np.ndarray]] = {k: [] for k in keys}
    # when each stream's entries happen: seconds from the episode's first frame (trace plot)
    clocks: dict[str, list[np.ndarray]] = {k: [] for k in keys}

    def keep_valid(name: str, s, values: np.ndarray) -> None:
        streams[name].append(values[s.valid])
        clocks[name].append(s.timestamps[s.valid] - s.timestamps[0])

    comp = {"raw": [], "angular": [], "abs_log_ratio": []}
    wrong = {"raw": [], "angular": [], "abs_log_ratio": []}
    log_ratio: dict[str, list[np.ndarray]] = {"short": [], "fixed": []}
    fwd: dict[str, list[float]] = {"Dream2Reward": [], "angle-only": []}
    fwd_view: list[str] = []  # the viewpoint of each forward clip
    rev: dict[str, list[float]] = {"Dream2Reward": [], "angle-only": []}
    examples: dict[str, dict] = {}
    bar = tqdm(total=len(recs), desc="eval", unit="ep", disable=not progress)
    for b in range(0, len(recs), chunk):
        eps = [ds.load(r) for r in recs[b : b + chunk]]
        inputs = [EpisodeInput(e.frames, e.task, timestamps=e.timestamps) for e in eps]
        full = model.score_episodes(inputs)
        for i, s in enumerate(full):
            v, m = s.valid, meta[b + i]
            keep_valid("Dream2Reward", s, s.raw)
            keep_valid("angle-only", s, s.angular)
            keep_valid("magnitude-only", s, s.magnitude)
            if "progress head" in streams:
                keep_valid("progress head", s, s.progress)
                w = model.config.progress_weight
                keep_valid(ANGLE_PROGRESS, s, with_progress(s.angular, s.progress, w))
                keep_valid(PAPER, s, s.raw - w * s.progress)
            comp["raw"].append(s.raw[v].mean())
            comp["angular"].append(s.angular[v].mean())
            comp["abs_log_ratio"].append(np.abs(s.log_ratio[v]).mean())
            if m["mode"] == "expert" and success[b + i]:
                log_ratio.setdefault(m["protocol"], []).append(s.log_ratio[v])
        backwards = [
            i
            for i in range(len(eps))
            if meta[b + i]["mode"] == "expert" and meta[b + i]["protocol"] == "short"
        ]
        if backwards:  # the same expert clips played backwards
            back = model.score_episodes([_reversed(inputs[i]) for i in backwards])
            for i, s in zip(backwards, back, strict=True):
                fwd_view.append(meta[b + i]["viewpoint"])
                fwd["Dream2Reward"].append(comp["raw"][b + i])
                fwd["angle-only"].append(comp["angular"][b + i])
                rev["Dream2Reward"].append(s.raw[s.valid].mean())
                rev["angle-only"].append(s.angular[s.valid].mean())
        if not quick:
            for s in denoising_energy(model, inputs):
                keep_valid("denoising-energy", s, s.raw)
        for name, sc in extra.items():
            native = sc.score_episodes(inputs)
            for s in native:
                keep_valid(name, s, s.raw)
            if combined and name == combined[1]:  # on Dream2Reward's steps, p_t of each
                for s, q in zip(full, native, strict=True):
                    keep_valid(combined[0], s, with_progress(s.raw, q.raw, progress_weight))
        if env_reward:  # step t's reward is that of the transition ending at observation t + 1
            streams[ENV_REWARD] += [e.steps.rewards if e.steps else None for e in eps]
            clocks[ENV_REWARD] += [
                e.steps.timestamps[1:] - e.timestamps[0] if e.steps else None for e in eps
            ]
        ok = [i for i, e in enumerate(eps) if e.success and pooled[b + i]]
        if ok and not quick:  # the same successful clips under a mismatched instruction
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
        bar.update(len(eps))
    bar.close()
    pick_examples(examples, recs, meta, success, pooled)

    if env_reward and any(r is None for r in streams[ENV_REWARD]):
        del streams[ENV_REWARD]  # steps without the env's reward: no reference row
    means = {k: np.array([x.mean() if len(x) else np.nan for x in st]) for k, st in streams.items()}
    keep = np.flatnonzero(pooled)
    ps, pt = success[keep], [task[i] for i in keep]
    results = {
        "dataset": str(ds.root),
        "dataset_provenance": rendered_by,
        "episodes": int(pooled.sum()),
        "successes": int(ps.sum()),
        "failures": int((~ps).sum()),
        "post_success_episodes": int((~pooled).sum()),
        "tasks": len(tasks),
        "quick": quick,
        "inference": inference or {},
        "methods": {},
    }
    for name, all_st in streams.items():
        st = [all_st[i] for i in keep]
        results["methods"][name] = {
            "auc": M.failure_auc(st, ps),
            "macro_auc": M.macro_failure_auc(st, ps, pt),
            "gap": M.success_failure_gap(st, ps),
            "mean_success": float(np.mean([s.mean() for s, ok in zip(st, ps, strict=True) if ok])),
            "mean_failure": float(
                np.mean([s.mean() for s, ok in zip(st, ps, strict=True) if not ok])
            ),
            **M.signal_quality(st, ps, pt),
            **M.credit_statistics(st, ps, pt),
        }
    results["breakdown"] = breakdown(means, success, meta)
    trained = trained_viewpoints(model.meta)
    results["intervals"] = _intervals(means, success, meta, keep, combined, trained)
    results["post_success"] = post_success(means, meta)
    results["hold"] = hold(means["Dream2Reward"], success, meta)
    if combined:
        results["hold_combined"] = {combined[0]: hold(means[combined[0]], success, meta)}
    results["direction"] = direction(fwd, rev)
    results["direction_by_viewpoint"] = {
        v: direction(*({k: [x[i] for i in ix] for k, x in d.items()} for d in (fwd, rev)))
        for v in sorted(set(fwd_view))
        for ix in [[i for i, w in enumerate(fwd_view) if w == v]]
    }
    results["trained_viewpoints"] = trained_viewpoints(model.meta)
    results["log_ratio"] = log_ratio_stats(log_ratio)
    comp_kept = {k: np.array(v)[keep].tolist() for k, v in comp.items()}
    wrong_kept = _reindex(wrong, keep)
    if not quick:
        results["mechanism"] = mechanism(comp_kept, wrong_kept, ps)
    results["examples"] = examples
    out.mkdir(parents=True, exist_ok=True)
    from dream2reward.evaluation.report import write_report

    kept = {k: [v[i] for i in keep] for k, v in streams.items()}
    kept_clocks = {k: [clocks[k][i] for i in keep] for k in kept}
    episodes = {  # who each kept stream is, so two reports can be compared (`comparison`)
        "id": [recs[i].id for i in keep],
        "task": pt,
        "protocol": [meta[i]["protocol"] for i in keep],
    }
    index = hashlib.sha256((ds.root / "episodes.jsonl").read_bytes()).hexdigest()
    episodes["dataset"] = [index]  # which dataset: the digest of its index
    write_report(out, results, kept, kept_clocks, ps, comp_kept, wrong_kept, log_ratio, episodes)
    return results


def _intervals(
    means: dict[str, np.ndarray],
    success: np.ndarray,
    meta: list[dict],
    keep: np.ndarray,
    combined: tuple[str, str] | None,
    trained: list[str] = (),
) -> dict:
    """Task-bootstrap intervals of the pooled and per-protocol AUCs of the pooled episodes
    (`keep`), and of the headline reward's lead over every other row (`interval`); with
    several viewpoints, also on the viewpoints the model was trained on (`trained`) and on the
    others (held out), each where it has both classes."""
    kept = [meta[i] for i in keep]
    subsets = {"pooled": np.arange(len(keep))}
    protocols = sorted({m["protocol"] for m in kept})
    if len(protocols) > 1:
        subsets |= {p: np.flatnonzero([m["protocol"] == p for m in kept]) for p in protocols}
    if len({m["viewpoint"] for m in kept}) > 1:
        seen = np.array([m["viewpoint"] in trained for m in kept])
        for name, ix in (("trained viewpoints", seen), ("held-out viewpoints", ~seen)):
            if len({bool(success[keep][i]) for i in np.flatnonzero(ix)}) == 2:
                subsets[name] = np.flatnonzero(ix)
    head = combined[0] if combined else "Dream2Reward"
    contrasts = [(head, m) for m in means if m != head]
    if head != "Dream2Reward":
        contrasts.append(("Dream2Reward", "angle-only"))
    return auc_intervals(
        {m: x[keep] for m, x in means.items()},
        success[keep],
        [m["task"] for m in kept],
        subsets,
        contrasts,
    )


def _reversed(e: EpisodeInput) -> EpisodeInput:
    """The clip played backwards: frames in reverse order, timestamps re-based to start at 0."""
    ts = np.asarray(e.timestamps)
    return EpisodeInput(np.ascontiguousarray(e.frames[::-1]), e.task, timestamps=ts[-1] - ts[::-1])


def _reindex(wrong: dict, keep: np.ndarray) -> dict:
    pos = {int(i): n for n, i in enumerate(keep)}
    return {k: [(pos[i], w) for i, w in v if i in pos] for k, v in wrong.items()}
