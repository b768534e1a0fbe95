"""`d2r distill`: a field that reaches its teacher's endpoint in fewer Euler steps.

The sampler starts every prediction from the same frozen noise x_0 (model.flow), so the
teacher's S-step Euler integration is a deterministic map from a context c = (history, g) at
the deployment horizon h to an endpoint x̂_1(c). A student with the teacher's architecture,
initialised from the teacher, is trained to reach that endpoint in s < S steps of its own:

    L_distil = E_c ‖ Euler_s(v_student; x_0 | c, h) - Euler_S(v_teacher; x_0 | c, h) ‖²

(mean over latent elements, in the normalised flow coordinates the field works in). With
s = 1 this is x_0 + v_student(x_0, τ=0 | c, h) regressed on the teacher's endpoint: the
straight path rectified flow is built for, read off the teacher instead of hoping its own
first step already lies on it. The contexts are drawn, as in training, from successful
demonstrations only (training.sampler, at κ = h); no failure, label or reward enters.

The student keeps everything else of the teacher: encoders, normaliser, flow target, noise,
readout constants and the progress heads and familiarity signal (they read the latents, not
the field). Only `ode_steps` and the field weights change, so the student needs its own
calibration (`d2r calibrate`), which `d2r distill --calibrate` runs on the same demos.
"""

from __future__ import annotations

import copy
import csv
import math
import shutil
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dream2reward.encoders import build_visual
from dream2reward.encoders.base import EncoderSpec
from dream2reward.foundations.errors import DataError, InputError
from dream2reward.model.checkpoint import CALIBRATION, digest, load_weights, save_model
from dream2reward.model.flow import euler_flow, euler_sample
from dream2reward.model.update import EMA
from dream2reward.training.latent_cache import LatentCache
from dream2reward.training.sampler import TransitionSampler
from dream2reward.training.trainer import positive_episodes

# what a student directory copies from its teacher beside the weights it replaces
KEPT = ("progress", "familiarity.safetensors")


@dataclass(frozen=True)
class DistillConfig:
    # Euler steps of the student (the teacher keeps its own `ode_steps`).
    student_steps: int = 1
    # Optimisation steps, examples per step, AdamW learning rate (cosine decay to 10 %).
    steps: int = 1500
    batch_size: int = 32
    lr: float = 1e-4
    # EMA decay of the served student weights.
    ema_decay: float = 0.99
    # Contexts whose teacher endpoints are computed once before training (the pool a
    # batch is drawn from), and further ones the logged error is measured on: drawn from the
    # same demonstrations, so that error tracks the fit; held-out fidelity is `d2r eval`'s.
    contexts: int = 8192
    val_contexts: int = 256
    seed: int = 0
    log_every: int = 50
    # Who runs the student's visual encoder (encoders.efficientnet RUNTIMES); None: the
    # teacher's. Part of the student's identity, so it is set before it is calibrated.
    runtime: str | None = None


def served_runtime(vision: EncoderSpec, runtime: str | None) -> str | None:
    """The `runtime` option to record for the student (None: keep the teacher's spec as it
    is); only the embedded EfficientNet-Lite encoders have one."""
    from dream2reward.encoders.efficientnet import RUNTIMES, WEIGHTS

    if runtime is None or runtime == vision.options.get("runtime", "torch"):
        return None
    if vision.id not in WEIGHTS or runtime not in RUNTIMES:
        raise InputError(
            f"encoder {vision.id!r} has no runtime {runtime!r}: the runtimes {RUNTIMES} are "
            f"options of {sorted(WEIGHTS)}"
        )
    return runtime


def endpoints(field, x0, history, goal, kappa, steps: int, chunk: int = 64) -> torch.Tensor:
    """Euler_steps(v; x_0 | history, goal, κ) for every row, eval mode, no grad, in chunks."""
    field.eval()
    start = x0.expand(min(chunk, len(history)), *x0.shape)
    return torch.cat(
        [
            euler_sample(field, start[: len(h)], h, k, g, steps)
            for h, g, k in zip(
                history.split(chunk), goal.split(chunk), kappa.split(chunk), strict=True
            )
        ]
    )


def distill(
    teacher_dir: str | Path,
    data: list[str | Path],
    out: str | Path,
    cfg: DistillConfig = DistillConfig(),
    progress: bool = True,
) -> Path:
    """Train a `cfg.student_steps`-step student of the checkpoint at `teacher_dir` on the
    contexts of the successful demonstrations in `data`; returns OUT/model."""
    from tqdm import tqdm

    from dream2reward.encoders import build_language

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    teacher = load_weights(teacher_dir)
    mc = teacher.config
    if mc.ode_steps == 1:
        raise InputError(f"{teacher_dir} already takes one Euler step: nothing to distil")
    if not 1 <= cfg.student_steps < mc.ode_steps:
        raise InputError(
            f"student_steps must be in 1..{mc.ode_steps - 1} (fewer than the teacher's "
            f"{mc.ode_steps} Euler steps), got {cfg.student_steps}"
        )
    runtime = served_runtime(mc.vision, cfg.runtime)
    records = positive_episodes(data)  # refuses a failure before any encoder is built
    vision, language = build_visual(mc.vision), build_language(mc.language)
    cache = LatentCache(out.parent / "latent-cache", vision, mc.fps)
    latents = []
    for ds, r in tqdm(records, desc="encode", unit="ep", disable=not progress):
        z = torch.from_numpy(cache.get(ds, r).astype(np.float32))
        with torch.no_grad():
            latents.append(teacher.normalizer(z))
    texts = sorted({r.task for _, r in records})
    with torch.no_grad():  # zeros without language, as training and the engine give the field
        embedded = {
            t: language.embed_one(t) if mc.use_language else torch.zeros(mc.text_dim) for t in texts
        }
    goals = torch.stack([embedded[r.task] for _, r in records])
    try:
        sampler = TransitionSampler(
            latents, goals, (mc.horizon,), mc.history, teacher.target, 0.0, mc.history_stride
        )
    except ValueError:
        raise DataError(
            ", ".join(map(str, data)),
            f"every episode is shorter than the horizon h = {mc.horizon} grid steps: "
            "distil on full demonstrations",
        ) from None
    gen = torch.Generator().manual_seed(cfg.seed)
    pool = sampler.sample(cfg.contexts + cfg.val_contexts, gen)
    x0 = (mc.noise_scale * teacher.noise).contiguous()
    kappa = pool.kappa
    target = torch.empty(len(kappa), *mc.latent_shape)
    bar = tqdm(total=len(kappa), desc="teacher", unit="ctx", disable=not progress)
    for i in range(0, len(kappa), 256):
        j = slice(i, i + 256)
        target[j] = endpoints(
            teacher.field, x0, pool.history[j], pool.goal[j], kappa[j], mc.ode_steps
        )
        bar.update(len(target[j]))
    bar.close()
    n = cfg.contexts
    student = copy.deepcopy(teacher.field)
    for p in student.parameters():
        p.requires_grad_(True)
    ema = EMA(student, cfg.ema_decay)
    opt = torch.optim.AdamW(student.parameters(), lr=cfg.lr, weight_decay=0.0)
    s = cfg.student_steps

    def error(field, idx) -> float:
        x1 = endpoints(field, x0, pool.history[idx], pool.goal[idx], kappa[idx], s)
        return float(torch.mean((x1 - target[idx]) ** 2))

    val = torch.arange(n, n + cfg.val_contexts)
    log = out / "metrics.csv"
    rows = [("step", "lr", "loss", "val_error")]
    rows.append((0, 0.0, float("nan"), error(teacher.field, val)))
    bar = tqdm(total=cfg.steps, desc="distill", unit="step", disable=not progress)
    losses = []
    for step in range(1, cfg.steps + 1):
        lr = cfg.lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * (step - 1) / cfg.steps)))
        for g in opt.param_groups:
            g["lr"] = lr
        idx = torch.randint(n, (cfg.batch_size,), generator=gen)
        student.train()
        start = x0.expand(len(idx), *x0.shape)
        x1 = euler_flow(student, start, pool.history[idx], kappa[idx], pool.goal[idx], s)
        loss = torch.mean((x1 - target[idx]) ** 2)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
        opt.step()
        ema.update(student)
        losses.append(float(loss.detach()))
        bar.update(1)
        if step % cfg.log_every == 0 or step == cfg.steps:
            rows.append((step, lr, float(np.mean(losses)), error(ema.model, val)))
            bar.set_postfix(loss=f"{np.mean(losses):.4f}", val=f"{rows[-1][3]:.4f}")
            losses = []
    bar.close()
    with log.open("w", newline="") as f:
        csv.writer(f).writerows(rows)
    model = out / "model"
    name = teacher.meta.get("name")
    meta = {
        **teacher.meta,
        **({"name": f"{name}-s{s}"} if name else {}),  # a student is another model
        "distilled": {
            "teacher": f"{name or Path(teacher_dir).name}@{digest(teacher_dir)}",
            "teacher_steps": mc.ode_steps,
            "data": [str(Path(d).resolve()) for d in data],
            "episodes": len(records),
            "settings": asdict(cfg),
            "val_error": {"teacher_at_student_steps": rows[1][3], "student": rows[-1][3]},
        },
    }
    served = mc.replace(ode_steps=s)
    if runtime is not None:
        options = {**mc.vision.options, "runtime": runtime}
        served = served.replace(vision=EncoderSpec(mc.vision.id, mc.vision.path, options))
    save_model(
        model,
        served,
        ema.model,
        teacher.normalizer,
        teacher.noise,
        meta=meta,
        target=teacher.target,
    )
    for name in KEPT:
        src = Path(teacher_dir) / name
        if src.is_dir():
            shutil.copytree(src, model / name, dirs_exist_ok=True)
        elif src.is_file():
            shutil.copy2(src, model / name)
    (model / CALIBRATION).unlink(missing_ok=True)  # the teacher's was of another raw reward
    return model
