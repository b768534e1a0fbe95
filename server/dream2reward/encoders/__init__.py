"""Frozen encoders, chosen by a string id plus an optional local path.

Visual: `efficientnet-lite0` (embedded default), `efficientnet-lite1` and `-lite2` (weights in
the `lite` extra), `hf-vision` (DINOv2/DINOv3/SigLIP from a
local directory). Language: `minilm` (embedded default), `hf-text` (any local text model).
"""

from __future__ import annotations

from dream2reward.encoders.base import (
    EncoderSpec,
    FrozenModule,
    LanguageEncoder,
    VisualEncoder,
)
from dream2reward.foundations.errors import CheckpointError

EFFICIENTNET_IDS = ("efficientnet-lite0", "efficientnet-lite1", "efficientnet-lite2")
VISUAL_IDS = (*EFFICIENTNET_IDS, "hf-vision")
LANGUAGE_IDS = ("minilm", "hf-text")
DEFAULT_VISUAL = EncoderSpec("efficientnet-lite0")
DEFAULT_LANGUAGE = EncoderSpec("minilm")


def build_visual(spec: EncoderSpec) -> VisualEncoder:
    if spec.id in EFFICIENTNET_IDS:
        from dream2reward.encoders.efficientnet import EfficientNetLiteEncoder

        return EfficientNetLiteEncoder(spec)
    if spec.id == "hf-vision":
        from dream2reward.encoders.hf_vision import HFVisionEncoder

        return HFVisionEncoder(spec)
    raise CheckpointError(f"unknown visual encoder id {spec.id!r}; choose from {VISUAL_IDS}")


def build_language(spec: EncoderSpec) -> LanguageEncoder:
    if spec.id in LANGUAGE_IDS:
        from dream2reward.encoders.hf_text import HFTextEncoder

        return HFTextEncoder(spec)
    raise CheckpointError(f"unknown language encoder id {spec.id!r}; choose from {LANGUAGE_IDS}")


__all__ = [
    "DEFAULT_LANGUAGE",
    "DEFAULT_VISUAL",
    "EncoderSpec",
    "FrozenModule",
    "LanguageEncoder",
    "VisualEncoder",
    "build_language",
    "build_visual",
]
