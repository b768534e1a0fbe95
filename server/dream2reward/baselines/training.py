"""`d2r train-baseline --kind progress|goal`: baselines on the same positives and encoders."""

from __future__ import annotations

import contextlib
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from dream2reward.baselines.common import encoders_meta, save_baseline
from dream2reward.baselines.progress import (
    LABELS,
    MAX_REWIND_COST,
    LabelRule,
    Mismatch,
    ProgressNet,
    rewind_batch,
    success_step,
)
from dream2reward.encoders import EncoderSpec, build_language, build_visual
from dream2reward.foundations.batch_invariance import Numerics
from dream2reward.foundations.errors import D2RError
from dream2reward.model.normalizer import LatentNormalizer
from dream2reward.training.latent_cache import LatentCache
from dream2reward.training.trainer import positive_episodes


def train_baseline(
    kind: str,
    data: list[str | Path],
    out: str | Path,
    fps: float,
    vision: EncoderSpec = EncoderSpec("efficientnet-lite0"),
    language: EncoderSpec = EncoderSpec("minilm"),
    steps: int = 2000,
    batch_size: int = 64,
    lr: float = 3e-4,
    history: int = 4,
    seed: int = 0,
    rewind_p: float = 0.5,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    net: dict | None = None,
    threads: int = 1,
    label: str = "time",
    rewind_cost: float = 1.0,
    mismatch: Mismatch = Mismatch(),
) -> Path:
    """Train a baseline; `net` overrides ProgressNet's width, depth, cond_dim (recorded in the
    checkpoint, which model.progress_head and ProgressRegression build from). Runs at
    `threads` intra-op threads: the network is small, and torch's default (one per core) ran
    at 1.3 s a step beside two rendering processes on a 2-core machine, against 20 steps/s
    with one (docs/eval-dev2/head-levers/rule.md)."""
    if kind not in ("progress", "goal"):
        raise D2RError(f"unknown baseline {kind!r}; choose progress or goal")
    out = Path(out)
    if label not in LABELS:
        raise D2RError(f"unknown progress label {label!r}; choose one of {', '.join(LABELS)}")
    if not 0 <= rewind_cost <= MAX_REWIND_COST:
        raise D2RError(
            f"rewind cost {rewind_cost} is out of range; give 0..{MAX_REWIND_COST:g} "
            "(1: a rewound frame keeps its own progress, ReWiND's)"
        )
    if kind == "progress":  # before the encoders run: the demonstrations' tasks
        mismatch.check(len({r.task for _, r in positive_episodes(data)}))
    with Numerics(threads).pinned():
        records, lat, norm, lenc, meta = _positives(
            kind, data, out, fps, vision, language, cache_dir, progress
        )
        if kind == "goal":
            goals = _goal_latents(lat, records, meta["tasks"])
            return save_baseline(out, {**meta, "name": "goal-similarity"}, norm, {"goals": goals})
        net_options = dict(net or {})
        torch.manual_seed(seed)  # before the network's initialisation
        fit = ProgressNet(meta["latent_shape"], history, lenc.dim, **net_options)
        ends, fallback = (None, 0) if label == "time" else _success_ends(records, lat, fps)
        plan = FitPlan(
            steps=steps,
            batch_size=batch_size,
            lr=lr,
            history=history,
            seed=seed,
            rewind_p=rewind_p,
            rule=LabelRule(ends, done=label == "done", rewind_cost=rewind_cost),
            mismatch=mismatch,
        )
        _fit_progress(fit, lat, records, lenc, plan, progress)
    meta = {
        **meta,
        "name": "progress-regression",
        "history": history,
        "rewind_p": rewind_p,
        "rewind_cost": rewind_cost,
        "steps": steps,
        "batch_size": batch_size,
        "net": net_options,
        "label": label,
        **({"label_fallback_episodes": fallback} if label != "time" else {}),
        **({"mismatch": {"p": mismatch.p, "near": mismatch.near}} if mismatch.p else {}),
    }
    return save_baseline(out, meta, norm, {f"net.{k}": v for k, v in fit.state_dict().items()})


def _positives(kind: str, data, out: Path, fps, vision, language, cache_dir, progress: bool):
    """The successful demonstrations' normalised grid latents, the language encoder and the
    checkpoint's encoder metadata."""
    from tqdm import tqdm

    with contextlib.redirect_stdout(io.StringIO()):
        venc = build_visual(vision)
    lenc = build_language(language)
    records = positive_episodes(data)
    cache = LatentCache(cache_dir or out.parent / "latent-cache", venc, fps)
    lat = [
        torch.from_numpy(cache.get(ds, r).astype(np.float32))
        for ds, r in tqdm(records, desc="encode", unit="ep", disable=not progress)
    ]
    norm = LatentNormalizer(venc.latent_shape[0]).fit(torch.cat(lat))
    with torch.no_grad():
        lat = [norm(z) for z in lat]
    meta = {
        **encoders_meta(venc.spec, lenc.spec, fps, venc.latent_shape),
        "kind": kind,
        "tasks": sorted({r.task for _, r in records}),
        "train_episodes": len(records),
    }
    return records, lat, norm, lenc, meta


def _goal_latents(lat, records, tasks) -> torch.Tensor:
    """(T, C, h, w): per task, the mean final latent of its demonstrations."""
    return torch.stack(
        [
            torch.stack(
                [z[-1] for z, (_, r) in zip(lat, records, strict=True) if r.task == t]
            ).mean(0)
            for t in tasks
        ]
    )


def _success_ends(records, lat, fps: float) -> tuple[np.ndarray, int]:
    """Per demonstration its t* (baselines.progress.success_step), and how many fell back to
    their last grid step (ReWiND's reading: the clip ends at success) because they recorded no
    success flag or no frame after it."""
    ends, fallback = [], 0
    for (ds, rec), z in zip(records, lat, strict=True):
        ep = ds.load(rec) if rec.env_steps else None  # no env steps recorded: no flags
        k = None if ep is None else success_step(ep.timestamps, ep.steps, fps)
        fallback += k is None
        ends.append(len(z) - 1 if k is None else min(k, len(z) - 1))
    return np.array(ends), fallback


def first_latents(lat: list[torch.Tensor], task_of: np.ndarray, n: int) -> np.ndarray:
    """(n, C·h·w): per task, the mean first latent of its demonstrations (what
    `Mismatch.others` ranks tasks by)."""
    first = [
        torch.stack([z[0] for z, e in zip(lat, task_of, strict=True) if e == i]) for i in range(n)
    ]
    return torch.stack([f.mean(0) for f in first]).flatten(1).numpy()


@dataclass(frozen=True)
class FitPlan:
    """How a progress head is fitted (train_baseline's arguments, the label rule built)."""

    # optimiser steps, each of one batch of clips
    steps: int
    # clips a step
    batch_size: int
    # AdamW's peak learning rate (a linear warm-up over 100 steps, times a cosine to 0)
    lr: float
    # H_p: the grid latents a clip holds
    history: int
    # seeds the clip draws (the mismatch draws use their own stream, [seed, 1])
    seed: int
    # the share of clips rewound (baselines.progress.rewind_batch)
    rewind_p: float
    # the labels, from --label and --rewind-cost
    rule: LabelRule
    # the instruction-mismatch negatives
    mismatch: Mismatch


def _fit_progress(net, lat, records, lenc, plan: FitPlan, progress: bool) -> None:
    """Rewind-augmented progress regression (baselines.progress.rewind_batch), cosine LR,
    labelled by `plan.rule` (baselines.progress.LabelRule), with `plan.mismatch`'s
    negatives."""
    from tqdm import tqdm

    rng, mis_rng = np.random.default_rng(plan.seed), np.random.default_rng([plan.seed, 1])
    opt = torch.optim.AdamW(net.parameters(), lr=plan.lr, weight_decay=0.01)
    flat = torch.cat(lat)
    lengths = np.array([len(z) for z in lat])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    tasks = sorted({r.task for _, r in records})
    task_of = np.array([tasks.index(r.task) for _, r in records])
    goals = torch.stack([lenc.embed_one(t) for t in tasks])
    others = plan.mismatch.others(first_latents(lat, task_of, len(tasks)))
    net.train()
    for step in tqdm(range(plan.steps), desc="train progress", unit="step", disable=not progress):
        for g in opt.param_groups:
            g["lr"] = (
                plan.lr * min(1.0, (step + 1) / 100) * 0.5 * (1 + np.cos(np.pi * step / plan.steps))
            )
        idx, eps, labels = rewind_batch(
            lengths, starts, plan.history, plan.batch_size, plan.rewind_p, rng, plan.rule
        )
        said, labels = plan.mismatch.apply(task_of[eps], labels, others, mis_rng)
        logits = net(flat[torch.from_numpy(idx)], goals[torch.from_numpy(said)])
        loss = torch.nn.functional.binary_cross_entropy_with_logits(
            logits, torch.from_numpy(labels).float()
        )
        opt.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 1.0)
        opt.step()
