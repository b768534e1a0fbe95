"""Warm start, `d2r train --init MODEL`: a run that begins from an exported checkpoint's
(EMA) field instead of a random one, e.g. to train the default model further on more
demonstrations or on a new robot's.

The field was trained in the init checkpoint's normalised latent space, so its normaliser and
displacement scales are kept, not refit on the new data. The optimiser, the step count and the
learning-rate schedule start afresh (`--steps` counts this run's steps). Every setting that
shapes the field or gives its inputs their meaning must match; inference settings (h, the
reward constants, the readout, ODE steps) need not, since `d2r calibrate` sets those.
"""

from __future__ import annotations

from pathlib import Path

from dream2reward.foundations.errors import D2RError
from dream2reward.model.checkpoint import ModelWeights, load_weights
from dream2reward.model.config import ModelConfig

# ModelConfig fields the field's weights depend on
ARCHITECTURE = (
    "vision",
    "language",
    "latent_shape",
    "text_dim",
    "fps",
    "history",
    "history_stride",
    "offsets",
    "noise_seed",
    "noise_scale",
    "target",
    "use_language",
    "field",
)


def warm_start(path: str | Path, config: ModelConfig) -> ModelWeights:
    """The checkpoint at `path`, checked to fit a run with model settings `config`."""
    weights = load_weights(path)
    mine, theirs = config.to_dict(), weights.config.to_dict()
    diff = [k for k in ARCHITECTURE if mine[k] != theirs[k]]
    if diff:
        shown = "; ".join(f"{k}: checkpoint {theirs[k]!r}, this run {mine[k]!r}" for k in diff)
        raise D2RError(
            f"--init {path} does not fit this run ({shown}); pass the checkpoint's settings "
            "(its config.json) or train from scratch without --init"
        )
    return weights
