"""Plug-in visual encoder: a DINOv2 / DINOv3 / SigLIP vision model from a local directory.

Loaded through `transformers` with `local_files_only=True` (nothing is downloaded). The
patch tokens of the last hidden state are reshaped to a grid: (N, C, S/p, S/p); leading
CLS / register tokens are dropped. Preprocessing: bicubic-free area resize to the model's
`image_size`, then the mean/std of the directory's `preprocessor_config.json` (ImageNet
mean/std when absent). The paper's RAEv2 / DINOv3 ViT-L/16 at 256 px gives (1024, 16, 16).

Too large to probe for batch-invariant call sizes at load, it runs on fixed-shape pairs, so
a frame's latent never depends on its batch-mates (dream2reward.foundations.batch_invariance).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import torch

from dream2reward.encoders.base import EncoderSpec, VisualEncoder
from dream2reward.foundations.errors import CheckpointError

IMAGENET_MEAN = [0.485, 0.456, 0.406]
IMAGENET_STD = [0.229, 0.224, 0.225]


class HFVisionEncoder(VisualEncoder):
    def __init__(self, spec: EncoderSpec):
        super().__init__()
        from transformers import AutoConfig, AutoModel
        from transformers.utils import logging as hf_logging

        hf_logging.disable_progress_bar()

        if not spec.path or not Path(spec.path).is_dir():
            raise CheckpointError(
                f"encoder {spec.id!r} needs a local model directory (path), got {spec.path!r}"
            )
        config = AutoConfig.from_pretrained(spec.path, local_files_only=True)
        model = AutoModel.from_pretrained(spec.path, local_files_only=True)
        if hasattr(model, "vision_model"):  # SigLIP / CLIP-style dual models
            model, config = model.vision_model, config.vision_config
        vcfg = getattr(config, "vision_config", None) or config
        self.model = model
        self.image_size = int(spec.options.get("image_size") or _size(vcfg.image_size))
        self.patch = int(_size(vcfg.patch_size))
        mean, std = _normalisation(Path(spec.path))
        self.mean = np.asarray(spec.options.get("mean", mean), dtype=np.float32)
        self.std = np.asarray(spec.options.get("std", std), dtype=np.float32)
        side = self.image_size // self.patch
        self.latent_shape = (int(vcfg.hidden_size), side, side)
        self.spec = EncoderSpec(
            id=spec.id,
            path=spec.path,
            options={
                **spec.options,
                "image_size": self.image_size,
                "mean": self.mean.tolist(),
                "std": self.std.tolist(),
            },
        )
        self.freeze()

    def preprocess(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        s = self.image_size
        out = np.stack(
            [
                f if f.shape[:2] == (s, s) else cv2.resize(f, (s, s), interpolation=cv2.INTER_AREA)
                for f in frames
            ]
        ).astype(np.float32)
        out = (out / 255.0 - self.mean) / self.std
        return torch.from_numpy(out).permute(0, 3, 1, 2).contiguous()

    def features(self, pixels: torch.Tensor) -> torch.Tensor:
        tokens = self.model(pixel_values=pixels).last_hidden_state  # (N, prefix + P, C)
        c, h, w = self.latent_shape
        grid = tokens[:, -h * w :, :]  # drop CLS / register tokens
        return grid.transpose(1, 2).reshape(len(pixels), c, h, w)


def _size(v: int | list | tuple) -> int:
    return int(v[0] if isinstance(v, list | tuple) else v)


def _normalisation(path: Path) -> tuple[list[float], list[float]]:
    cfg = path / "preprocessor_config.json"
    if cfg.is_file():
        d = json.loads(cfg.read_text())
        return d.get("image_mean", IMAGENET_MEAN), d.get("image_std", IMAGENET_STD)
    return IMAGENET_MEAN, IMAGENET_STD
