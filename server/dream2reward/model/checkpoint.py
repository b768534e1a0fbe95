"""Checkpoint format: a directory with

    config.json          ModelConfig (encoder ids and options, latent shape, H, h, K, fps,
                         ODE steps, noise seed, reward constants, version)
    model.safetensors    EMA field weights (`field.*`), normaliser (`normalizer.*`), the
                         frozen initial noise (`noise.x0`), the flow target's displacement
                         scales (`target.scale`; absent in endpoint-space checkpoints)
    calibration.json     per-task (μ, σ) of the raw reward and what it was estimated on
                         (optional; model.reward_identity drops a stale one at load)
    progress/            a progress head (optional; model.progress_head): the served reward
                         adds progress_weight · p_t

No pickle anywhere: tensors in safetensors, everything else JSON.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file

from dream2reward import __version__
from dream2reward.foundations.errors import CheckpointError, InputError
from dream2reward.model import progress_head
from dream2reward.model.calibration import Calibration
from dream2reward.model.config import FORMAT_VERSION, ModelConfig
from dream2reward.model.field import VelocityField
from dream2reward.model.normalizer import LatentNormalizer
from dream2reward.model.progress_head import ProgressHead, load_progress_head
from dream2reward.model.reward import RewardParams
from dream2reward.model.target import FlowTarget

CONFIG, WEIGHTS, CALIBRATION = "config.json", "model.safetensors", "calibration.json"
FILES = (WEIGHTS, CONFIG, CALIBRATION)  # what a checkpoint is (its identity: `digest`)


@dataclass
class ModelWeights:
    config: ModelConfig
    field: VelocityField
    normalizer: LatentNormalizer
    noise: torch.Tensor
    calibration: Calibration
    meta: dict
    target: FlowTarget
    progress: ProgressHead | None = None


# the motion noise floor: this percentile of the training displacement norms ‖z_t - z_{t-h}‖
# (normalised latents; a still arm's rendering jitter lies below it), stored by `d2r train`
FLOOR_PERCENTILE = "5"


def motion_floor(meta: dict, horizon: int | None = None) -> float | None:
    """The checkpoint's motion noise floor at deployment horizon `horizon` (default: the
    horizon it was trained for), or None where it stores no statistics for that horizon."""
    stats = meta.get("motion", {})
    if horizon is not None and stats.get("horizon", horizon) != horizon:
        stats = meta.get("motion_by_offset", {}).get(str(horizon), {})
    p = stats.get("percentiles", {})
    return float(p[FLOOR_PERCENTILE]) if FLOOR_PERCENTILE in p else None


def digest(path: str | Path, files: tuple[str, ...] | None = None) -> str:
    """A checkpoint's identity, 12 hex digits of a sha256 of its `files` (default: the weights,
    the settings, i.e. config.json's Euler steps, horizon and reward constants, and the
    calibration, and the progress head's files where it has one), so a copy is the same
    checkpoint and one recalibrated or set to other inference settings is another. A missing
    file hashes as empty. Baselines pass theirs."""
    if files is None:
        files = FILES + head_files(path)
    h = hashlib.sha256()
    for name in files:
        f = Path(path) / name
        h.update(name.encode() + b"\0")
        if f.is_file():
            with f.open("rb") as fh:
                while chunk := fh.read(1 << 20):
                    h.update(chunk)
    return h.hexdigest()[:12]


def head_files(path: str | Path) -> tuple[str, ...]:
    """The progress head's files of the checkpoint at `path` (none where it has no head)."""
    return progress_head.FILES if (Path(path) / progress_head.DIR).is_dir() else ()


def read_config(path: str | Path) -> tuple[ModelConfig, dict]:
    """A checkpoint's config.json: its ModelConfig and its meta (CheckpointError if it is
    missing, unreadable or newer than this dream2reward), without loading the weights."""
    path = Path(path)
    if not path.exists():
        raise CheckpointError(
            f"no checkpoint at {path}; train one with `d2r train` or pass "
            "the directory of an existing checkpoint"
        )
    if not (path / CONFIG).is_file() or not (path / WEIGHTS).is_file():
        raise CheckpointError(
            f"{path} is not a Dream2Reward checkpoint: expected {CONFIG} and {WEIGHTS} in it"
        )
    try:
        doc = json.loads((path / CONFIG).read_text())
        fmt = doc["config"].get("format_version", FORMAT_VERSION)
        if fmt > FORMAT_VERSION:
            raise CheckpointError(
                f"{path}: checkpoint format {fmt} is newer than this "
                f"dream2reward ({FORMAT_VERSION}); upgrade dream2reward"
            )
        return ModelConfig.from_dict(doc["config"]), doc.get("meta", {})
    except CheckpointError:
        raise
    except Exception as e:
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(e).__name__}: {e})") from None


def update_config(
    path: str | Path,
    horizon: int | None = None,
    reward: RewardParams | None = None,
    ode_steps: int | None = None,
    progress_weight: float | None = None,
):
    """Rewrite inference settings of a checkpoint's config.json: the deployment horizon h,
    the reward constants, the Euler steps and/or the progress weight w. The result is
    validated as a ModelConfig first (h ∈ K, steps in range), so a refused change leaves the
    file as it was (ValueError)."""
    p = Path(path) / CONFIG
    doc = json.loads(p.read_text())
    if progress_weight is not None:
        doc["config"]["progress_weight"] = progress_weight
    if horizon is not None:
        doc["config"]["horizon"] = horizon
    if ode_steps is not None:
        doc["config"]["ode_steps"] = ode_steps
    if reward is not None:
        doc["config"]["reward"] = asdict(reward)
    ModelConfig.from_dict(doc["config"])
    p.write_text(json.dumps(doc, indent=1))


def frozen_noise(config: ModelConfig) -> torch.Tensor:
    """The global initial-noise tensor x_0 ~ N(0, I) of latent shape, from `noise_seed`."""
    g = torch.Generator().manual_seed(config.noise_seed)
    return torch.randn(config.latent_shape, generator=g)


def build_target(config: ModelConfig) -> FlowTarget:
    return FlowTarget(config.target, config.offsets)


def build_field(config: ModelConfig) -> VelocityField:
    return VelocityField(
        config.latent_shape,
        config.history,
        config.text_dim,
        config.field,
        max_offset=max(config.offsets),
    )


def save_model(
    path: str | Path,
    config: ModelConfig,
    field: VelocityField,
    normalizer: LatentNormalizer,
    noise: torch.Tensor,
    calibration: Calibration | None = None,
    meta: dict | None = None,
    target: FlowTarget | None = None,
) -> Path:
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    tensors = {f"field.{k}": v.detach().contiguous() for k, v in field.state_dict().items()}
    tensors |= {f"normalizer.{k}": v.contiguous() for k, v in normalizer.state_dict().items()}
    tensors["noise.x0"] = noise.contiguous()
    if target is not None:
        tensors["target.scale"] = target.scale.contiguous()
    save_file(tensors, str(path / WEIGHTS))
    doc = {"config": config.to_dict(), "dream2reward_version": __version__, "meta": meta or {}}
    (path / CONFIG).write_text(json.dumps(doc, indent=1))
    if calibration is not None and calibration.stats:
        calibration.save(path / CALIBRATION)
    return path


def inference_config(config: ModelConfig, inference: dict | None) -> ModelConfig:
    """`config` with the inference overrides applied (ModelConfig.with_inference); a setting
    that cannot be overridden or a value of the wrong kind is an InputError naming it."""
    try:
        return config.with_inference(inference)
    except ValueError as e:
        raise InputError(str(e)) from None


def load_weights(path: str | Path) -> ModelWeights:
    path = Path(path)
    config, meta = read_config(path)
    try:
        tensors = load_file(str(path / WEIGHTS))
    except Exception as e:
        raise CheckpointError(f"{path}: unreadable checkpoint ({type(e).__name__}: {e})") from None
    field = build_field(config)
    normalizer = LatentNormalizer(config.latent_shape[0])
    try:
        field.load_state_dict({k[6:]: v for k, v in tensors.items() if k.startswith("field.")})
        normalizer.load_state_dict(
            {k[11:]: v for k, v in tensors.items() if k.startswith("normalizer.")}
        )
        noise = tensors["noise.x0"]
        target = build_target(config)
        if "target.scale" in tensors:
            target.load_state_dict({"scale": tensors["target.scale"]})
    except (RuntimeError, KeyError) as e:
        raise CheckpointError(f"{path}: weights do not match config.json ({e})") from None
    head = load_progress_head(path, config, normalizer)
    if config.progress_weight and head is None:
        raise CheckpointError(
            f"{path}: config.json sets progress_weight {config.progress_weight} but the "
            f"checkpoint has no {progress_head.DIR}/ head; copy the head back, or set "
            '"progress_weight": 0 in its config.json'
        )
    return ModelWeights(
        config,
        field,
        normalizer,
        noise,
        Calibration.load(path / CALIBRATION),
        meta,
        target,
        head,
    )
