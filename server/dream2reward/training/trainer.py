"""`d2r train`: multi-horizon rectified flow on positive demonstrations.

    d2r train --data DIR [--data DIR ...] --out RUN [--steps N ...]
    torchrun --nproc-per-node 2 -m dream2reward.cli.main train ...   (DDP, gloo on CPU)

RUN/model/         the EMA checkpoint (loadable by RewardModel.load), refreshed at every
                   checkpoint, so an interrupted run always leaves a usable model
RUN/state/         training state for resume (see training.state)
RUN/metrics.csv    step, lr, train loss, validation loss (EMA weights, held-out episodes)

Killing the process and running the same command again resumes from the last checkpoint
and continues bit-for-bit as if it had not stopped (same batches, same noise).
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dream2reward.data.dataset import Dataset, EpisodeRecord
from dream2reward.data.viewpoint import recorded_kind, trained_viewpoints
from dream2reward.encoders import build_language, build_visual
from dream2reward.foundations.errors import D2RError, DataError
from dream2reward.model import progress_head
from dream2reward.model.checkpoint import (
    build_field,
    build_target,
    frozen_noise,
    read_config,
    save_model,
)
from dream2reward.model.config import ModelConfig
from dream2reward.model.normalizer import LatentNormalizer
from dream2reward.model.update import EMA, train_step
from dream2reward.training.latent_cache import LatentCache
from dream2reward.training.sampler import TransitionSampler, simulate_camera
from dream2reward.training.state import load_state, restore_optimizer, save_state
from dream2reward.training.warm_start import warm_start


@dataclass(frozen=True)
class TrainConfig:
    # Optimisation steps in total (a resumed run continues up to this).
    steps: int = 2000
    # Examples per step, summed over DDP processes.
    batch_size: int = 64
    # AdamW peak learning rate and weight decay.
    lr: float = 3e-4
    weight_decay: float = 0.01
    # Linear warm-up steps, then cosine decay to `min_lr_ratio` · lr.
    warmup_steps: int = 100
    min_lr_ratio: float = 0.1
    # Gradient-norm clip (0 disables).
    grad_clip: float = 1.0
    # EMA decay of the inference weights.
    ema_decay: float = 0.999
    # Seed of data sampling, flow noise and the train/validation split.
    seed: int = 0
    # Fraction of episodes held out for validation loss (at least one when > 0).
    val_fraction: float = 0.05
    # Validation examples (fixed) and how often to evaluate / checkpoint / log.
    val_examples: int = 256
    val_every: int = 250
    ckpt_every: int = 250
    log_every: int = 25
    # Latent cache directory (default: RUN/../latent-cache shared between runs).
    cache_dir: str | None = None
    # Fraction of training contexts given a still history (see training.sampler).
    history_dropout: float = 0.0
    # Frame-rate augmentation: every training episode also as cameras at these rates see it.
    camera_rates: tuple[float, ...] = ()
    # Warm start: begin from this exported checkpoint's field (see training.warm_start).
    init: str | None = None


def train(
    data: list[str | Path],
    out: str | Path,
    model_cfg: ModelConfig,
    cfg: TrainConfig = TrainConfig(),
    progress: bool = True,
) -> Path:
    """Train (or resume) a Dream2Reward field; returns the exported model directory."""
    from tqdm import tqdm

    out = Path(out)
    rank, world = _init_distributed()
    torch.manual_seed(cfg.seed)
    with contextlib.redirect_stdout(io.StringIO()):
        vision = build_visual(model_cfg.vision)
    language = build_language(model_cfg.language)
    model_cfg = model_cfg.replace(
        vision=vision.spec,
        language=language.spec,
        latent_shape=tuple(vision.latent_shape),
        text_dim=language.dim,
    )
    settings = {
        "model": model_cfg.to_dict(),
        "train": asdict(cfg),
        "data": [str(Path(d).resolve()) for d in data],
    }
    out.mkdir(parents=True, exist_ok=True)
    resumed = load_state(out)
    if resumed is not None:
        prev = {k: resumed[0][k] for k in ("model", "train", "data")}
        # a setting added since the run was saved takes its default (ModelConfig's own)
        prev["model"] = ModelConfig.from_dict(prev["model"]).to_dict()
        if _strip(prev) != _strip(settings):
            raise D2RError(
                f"{out} holds a run with different settings; pass a new --out "
                "(or delete it) to start over"
            )

    init = warm_start(cfg.init, model_cfg) if cfg.init else None  # checked before encoding
    init_meta = read_config(cfg.init)[1] if cfg.init else {}
    records = positive_episodes(data)
    train_recs, val_recs = _split(records, cfg)
    cache = LatentCache(cfg.cache_dir or out.parent / "latent-cache", vision, model_cfg.fps)
    to_encode = [(ds, r) for ds, r in train_recs + val_recs]
    mine = to_encode[rank::world]  # each process encodes its share; the cache is shared
    for ds, r in tqdm(mine, desc="encode", unit="ep", disable=not progress or rank != 0):
        cache.get(ds, r)
    _barrier(world)
    train_lat = [torch.from_numpy(cache.get(ds, r).astype(np.float32)) for ds, r in train_recs]
    val_lat = [torch.from_numpy(cache.get(ds, r).astype(np.float32)) for ds, r in val_recs]

    if init is not None:  # the field's input space is the init checkpoint's: keep it
        normalizer = init.normalizer
    else:
        normalizer = LatentNormalizer(model_cfg.latent_shape[0]).fit(torch.cat(train_lat))
    with torch.no_grad():
        train_lat = [normalizer(z) for z in train_lat]
        val_lat = [normalizer(z) for z in val_lat]
    target = init.target if init is not None else build_target(model_cfg).fit(train_lat)
    goals = {
        t: (language.embed_one(t) if model_cfg.use_language else torch.zeros(model_cfg.text_dim))
        for t in {r.task for _, r in records}
    }
    train_tasks = [r.task for _, r in train_recs]
    viewpoints = {recorded_kind(r.model_extra or {}, r.source) for _, r in train_recs}
    viewpoints = sorted(viewpoints | set(trained_viewpoints(init_meta) if cfg.init else ()))
    for rate in cfg.camera_rates:  # frame-rate augmentation
        train_lat += [simulate_camera(z, model_cfg.fps, rate) for z in train_lat[: len(train_recs)]]
        train_tasks += [r.task for _, r in train_recs]
    sampler = _sampler(train_lat, train_tasks, goals, target, model_cfg, cfg.history_dropout)
    val_batch = None
    if val_lat:
        val_sampler = _sampler(val_lat, [r.task for _, r in val_recs], goals, target, model_cfg)
        val_batch = val_sampler.sample(cfg.val_examples, torch.Generator().manual_seed(cfg.seed))
    # every trained offset could be the deployment horizon (`d2r calibrate --horizon`);
    # "motion" stays the trained h's entry, which older readers look up
    motion_by_offset = {
        str(k): motion_statistics(train_lat[: len(train_recs)], k) for k in model_cfg.offsets
    }
    motion = motion_by_offset[str(model_cfg.horizon)]

    field = build_field(model_cfg)
    if init is not None:
        field.load_state_dict(init.field.state_dict())
    ema = EMA(field, cfg.ema_decay)
    opt = torch.optim.AdamW(field.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed * 1000 + rank)
    noise = frozen_noise(model_cfg)
    step = 0
    if resumed is not None:
        doc, tensors = resumed
        step = doc["step"]
        field.load_state_dict(_prefixed(tensors, "field."))
        ema.model.load_state_dict(_prefixed(tensors, "ema."))
        normalizer.load_state_dict(_prefixed(tensors, "normalizer."))
        if "target.scale" in tensors:
            target.load_state_dict(_prefixed(tensors, "target."))
        restore_optimizer(opt, doc, tensors)
        gen.set_state(tensors[f"rng.{rank}"] if f"rng.{rank}" in tensors else tensors["rng.0"])
    net = field
    if world > 1:
        net = torch.nn.parallel.DistributedDataParallel(field)

    metrics = out / "metrics.csv"
    if rank == 0 and not metrics.exists():
        metrics.write_text("step,lr,loss,val_loss\n")
    bar = tqdm(
        total=cfg.steps, initial=step, desc="train", unit="step", disable=not progress or rank != 0
    )
    losses: list[float] = []
    while step < cfg.steps:
        for g in opt.param_groups:
            g["lr"] = _lr(step, cfg)
        batch = sampler.sample(cfg.batch_size // world, gen)
        losses.append(train_step(net, opt, batch, gen, cfg.grad_clip))
        ema.update(field)
        step += 1
        bar.update(1)
        val = (
            _validate(ema.model, val_batch, cfg.seed)
            if (val_batch is not None and (step % cfg.val_every == 0 or step == cfg.steps))
            else None
        )
        if rank == 0 and (step % cfg.log_every == 0 or val is not None or step == cfg.steps):
            with metrics.open("a", newline="") as f:
                csv.writer(f).writerow(
                    [
                        step,
                        f"{_lr(step - 1, cfg):.6g}",
                        f"{np.mean(losses):.6f}",
                        "" if val is None else f"{val:.6f}",
                    ]
                )
            bar.set_postfix(loss=f"{np.mean(losses):.4f}", **({"val": f"{val:.4f}"} if val else {}))
            losses = []
        if step % cfg.ckpt_every == 0 or step == cfg.steps:
            rngs = _gather_rng(gen, world)
            if rank == 0:
                tensors = {
                    **{f"field.{k}": v for k, v in field.state_dict().items()},
                    **{f"ema.{k}": v for k, v in ema.model.state_dict().items()},
                    **{f"normalizer.{k}": v for k, v in normalizer.state_dict().items()},
                    **{f"target.{k}": v for k, v in target.state_dict().items()},
                    **{f"rng.{r}": s for r, s in enumerate(rngs)},
                }
                save_state(
                    out,
                    step,
                    tensors,
                    opt,
                    {
                        **settings,
                        "train_episodes": [r.id for _, r in train_recs],
                        "val_episodes": [r.id for _, r in val_recs],
                    },
                )
                save_model(
                    out / "model",
                    model_cfg,
                    ema.model,
                    normalizer,
                    noise,
                    meta={
                        "step": step,
                        "train_episodes": len(train_recs),
                        "tasks": sorted(set(goals) | set(init_meta.get("tasks", []))),
                        "viewpoints": viewpoints,
                        "data": settings["data"],
                        "motion": motion,
                        "motion_by_offset": motion_by_offset,
                        **({"init": str(Path(cfg.init).resolve())} if cfg.init else {}),
                    },
                    target=target,
                )
                if init is not None and init.progress is not None:  # --init keeps the
                    # normaliser, so the init's progress head reads this field's latents too
                    shutil.copytree(
                        Path(cfg.init) / progress_head.DIR,
                        out / "model" / progress_head.DIR,
                        dirs_exist_ok=True,
                    )
            _barrier(world)
    bar.close()
    return out / "model"


def positive_episodes(data: list[str | Path]) -> list[tuple[Dataset, EpisodeRecord]]:
    """Every episode of the datasets; refuses any episode labelled as a failure."""
    out = []
    for d in data:
        ds = Dataset(d)
        bad = [r.id for r in ds if r.success is False]
        if bad:
            raise DataError(
                ds.root,
                f"{len(bad)} episodes are labelled success=false "
                f"(e.g. {bad[:3]}); Dream2Reward trains on successful "
                "demonstrations only: remove them or use an expert-only dataset",
            )
        out += [(ds, r) for r in ds]
    if not out:
        raise DataError(", ".join(map(str, data)), "no episodes to train on")
    return out


def _split(records, cfg: TrainConfig):
    rng = np.random.default_rng(cfg.seed)
    order = rng.permutation(len(records))
    n_val = (
        0
        if cfg.val_fraction <= 0 or len(records) < 2
        else max(1, round(cfg.val_fraction * len(records)))
    )
    val = sorted(order[:n_val])
    train = sorted(order[n_val:])
    return [records[i] for i in train], [records[i] for i in val]


def _sampler(
    latents, tasks, goals, target, model_cfg: ModelConfig, history_dropout: float = 0.0
) -> TransitionSampler:
    g = torch.stack([goals[t] for t in tasks])
    m = model_cfg
    return TransitionSampler(
        latents, g, m.offsets, m.history, target, history_dropout, m.history_stride
    )


def motion_statistics(episodes: list[torch.Tensor], h: int) -> dict:
    """Percentiles of the observed displacement norm ‖z_t - z_{t-h}‖ over training
    transitions (normalised latents), and the fraction that are exactly zero (a still arm in
    a deterministic renderer): what the reward's ε_num is weighed against."""
    norms = torch.cat(
        [
            torch.linalg.vector_norm((z[h:] - z[:-h]).flatten(1).double(), dim=1)
            for z in episodes
            if len(z) > h
        ]
        or [torch.empty(0, dtype=torch.float64)]
    ).numpy()
    qs = (1, 5, 10, 25, 50, 75, 90)
    if len(norms) == 0:  # every episode shorter than h: no floor at this horizon
        return {"horizon": h, "transitions": 0}
    return {
        "horizon": h,
        "transitions": len(norms),
        "zero_fraction": float(np.mean(norms == 0)),
        "percentiles": {str(q): float(np.percentile(norms, q)) for q in qs},
    }


@torch.no_grad()
def _validate(field, batch, seed: int) -> float:
    from dream2reward.model.flow import flow_matching_loss

    return float(
        flow_matching_loss(
            field,
            batch.z1,
            batch.history,
            batch.kappa,
            batch.goal,
            torch.Generator().manual_seed(seed + 1),
        )
    )


def _lr(step: int, cfg: TrainConfig) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    frac = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * (
        cfg.min_lr_ratio + (1 - cfg.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * frac))
    )


def _prefixed(tensors: dict, prefix: str) -> dict:
    return {k[len(prefix) :]: v for k, v in tensors.items() if k.startswith(prefix)}


def _strip(settings: dict) -> str:
    s = json.loads(json.dumps(settings))
    s["train"].pop("steps", None)  # extending a run is allowed
    for k in ("val_every", "ckpt_every", "log_every"):
        s["train"].pop(k, None)
    return json.dumps(s, sort_keys=True)


def _init_distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("gloo")
    if world > 1:
        return torch.distributed.get_rank(), world
    return 0, 1


def _barrier(world: int) -> None:
    if world > 1:
        torch.distributed.barrier()


def _gather_rng(gen: torch.Generator, world: int) -> list[torch.Tensor]:
    state = gen.get_state()
    if world == 1:
        return [state]
    out = [torch.empty_like(state) for _ in range(world)]
    torch.distributed.all_gather(out, state)
    return out
