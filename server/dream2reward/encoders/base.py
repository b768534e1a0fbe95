"""Encoder interfaces, the frozen-module contract and encoder specs (id + local path + options).

Encoders are frozen: eval mode, `requires_grad=False`, and `train()` cannot switch them back.
They are never handed to an optimizer (the field's `parameters()` do not include them).
A visual encoder says how to preprocess frames and compute features; frames become latents
only through `dream2reward.foundations.batch_invariance.FrameEncoder` (the one encode path).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn


@dataclass(frozen=True)
class EncoderSpec:
    """Which encoder: a registry id, an optional local directory, and encoder options."""

    # Registry id, e.g. "efficientnet-lite0", "hf-vision", "minilm", "hf-text".
    id: str
    # Local model directory for `transformers` plug-ins; None for embedded encoders.
    path: str | None = None
    # Encoder-specific options (resolution, feature layer, pooling), JSON-serialisable.
    options: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {"id": self.id, "path": self.path, "options": dict(self.options)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EncoderSpec:
        return cls(id=d["id"], path=d.get("path"), options=dict(d.get("options") or {}))

    def latent_options(self) -> dict[str, Any]:
        """The options the latent space depends on: all but `runtime`, which decides only the
        last bits (encoders.onnx_graph). A network trained on one runtime's latents (a
        progress head) reads the other's."""
        return {k: v for k, v in self.options.items() if k != "runtime"}

    def identity(self) -> str:
        """What must match between a checkpoint and the encoder it is loaded with (not the path)."""
        return json.dumps({"id": self.id, "options": self.options}, sort_keys=True)


class FrozenModule(nn.Module):
    """A module whose parameters are frozen and which stays in eval mode."""

    def freeze(self) -> None:
        for p in self.parameters():
            p.requires_grad_(False)
        super().train(False)

    def train(self, mode: bool = True) -> FrozenModule:
        return super().train(False)  # frozen encoders never leave eval mode


class VisualEncoder(FrozenModule):
    """uint8 RGB frames (N, H, W, 3) of any size -> spatial latents (N, C, h, w) float32."""

    spec: EncoderSpec
    # (C, h, w) of one latent.
    latent_shape: tuple[int, int, int]
    # `features` may run as a TorchScript trace (no control flow on its data or on its row
    # count: one trace serves every row count, checked against eager at each; tested bitwise
    # against eager). Plug-ins stay eager unless they say so.
    traceable: bool = False
    # Cheap enough to probe for batch-invariant call sizes at load; otherwise frames are
    # encoded in fixed pairs (dream2reward.foundations.batch_invariance).
    probe_sizes: bool = False

    def preprocess(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        """N frames (H, W, 3) uint8, sizes may differ -> model input (resize + normalisation)."""
        raise NotImplementedError

    def features(self, pixels: torch.Tensor) -> torch.Tensor:
        """Model input -> (N, C, h, w)."""
        raise NotImplementedError


class LanguageEncoder(FrozenModule):
    """Goal text -> fixed-size embedding (D,) float32. Always one text at a time, so the
    embedding of a text never depends on which other texts were embedded with it."""

    spec: EncoderSpec
    dim: int

    def embed_one(self, text: str) -> torch.Tensor:
        raise NotImplementedError

    @torch.no_grad()
    def embed(self, texts: list[str]) -> torch.Tensor:
        return (
            torch.stack([self.embed_one(t) for t in texts]) if texts else torch.empty(0, self.dim)
        )
