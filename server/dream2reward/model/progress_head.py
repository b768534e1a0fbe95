"""The progress head p_t: a progress regression over the H_p newest grid latents and the goal
(ROBOMETER / ReWiND style; `d2r train-baseline --kind progress` trains one on the same
successful demonstrations, rewind-augmented), carried in a checkpoint beside the field so the
served reward can add w·p_t (`model.reward.with_progress`).

A checkpoint holds it as the subdirectory `progress/`: a progress baseline checkpoint as
`d2r train-baseline` writes it (baseline.json, weights.safetensors), on the model's encoders
and grid. It reads the engine's normalised latents n_f(z) and maps them to its own
normalisation n_p(n_f^{-1}(·)), so it needs no second encoder pass; rows are independent.
"""

from __future__ import annotations

import json
from pathlib import Path

import torch
import torch.nn.functional as F
from safetensors.torch import load_file
from torch import nn

from dream2reward.encoders.base import EncoderSpec
from dream2reward.foundations.errors import CheckpointError
from dream2reward.model.context import context_span
from dream2reward.model.field import FiLMBlock, RowLinear
from dream2reward.model.normalizer import LatentNormalizer

DIR, META, WEIGHTS = "progress", "baseline.json", "weights.safetensors"  # baselines.common too
FILES = (f"{DIR}/{META}", f"{DIR}/{WEIGHTS}")  # part of a checkpoint's identity when present


class ProgressNet(nn.Module):
    def __init__(
        self,
        latent_shape: tuple[int, int, int],
        history: int,
        text_dim: int,
        width: int = 64,
        depth: int = 2,
        cond_dim: int = 128,
    ):
        super().__init__()
        c, h, w = latent_shape
        self.inp = nn.Conv2d(history * c, width, 1)
        self.pos = nn.Parameter(torch.zeros(1, width, h, w))
        self.goal = RowLinear(text_dim, cond_dim)
        self.blocks = nn.ModuleList(FiLMBlock(width, cond_dim) for _ in range(depth))
        self.head = RowLinear(width, 1)

    def forward(self, history: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """history (N, H, C, h, w), goal (N, D) -> progress logits (N,)."""
        y = self.inp(history.flatten(1, 2)) + self.pos
        cond = F.silu(self.goal(goal))
        for b in self.blocks:
            y = b(y, b.film(cond))
        return self.head(y.mean(dim=(2, 3)))[:, 0]


class ProgressHead(nn.Module):
    """p_t = σ(net(n_p(n_f^{-1}(y)), g)) for the H_p newest normalised latents y of step t.

    A mixture (`baselines.mixture`, meta "members") is p_t = Σ_i v_i σ(net_i(n_i(n_f^{-1}(y_i)),
    g)), each member reading its own H_i newest latents y_i, weights v_i summing to 1, so p_t
    stays in [0, 1]; a single head is the one member at v = 1 (bit for bit the head alone)."""

    def __init__(self, meta: dict, tensors: dict[str, torch.Tensor], field_norm: LatentNormalizer):
        super().__init__()
        self.meta = meta
        self.field_norm = field_norm
        if "members" in meta:
            parts = [
                (m, {k[len(f"m{i}.") :]: v for k, v in tensors.items() if k.startswith(f"m{i}.")})
                for i, m in enumerate(meta["members"])
            ]
        else:
            parts = [({**meta, "weight": 1.0}, tensors)]
        self.weights = [float(m["weight"]) for m, _ in parts]
        self.histories = [int(m["history"]) for m, _ in parts]
        self.history = max(self.histories)
        self.own_norms = nn.ModuleList()
        self.nets = nn.ModuleList()
        for m, t in parts:
            norm = LatentNormalizer(int(meta["channels"]))
            norm.load_state_dict({"mean": t["normalizer.mean"], "std": t["normalizer.std"]})
            net = ProgressNet(
                tuple(meta["latent_shape"]),
                int(m["history"]),
                int(meta["text_dim"]),
                **m.get("net", {}),
            )
            net.load_state_dict({k[4:]: v for k, v in t.items() if k.startswith("net.")})
            self.own_norms.append(norm)
            self.nets.append(net)
        self.eval()
        for p in self.parameters():
            p.requires_grad_(False)

    @torch.no_grad()
    def forward(self, recent: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """recent (N, H_p, C, h, w) engine latents, oldest first; goal (N, D_g) -> p (N,)."""
        n, terms = recent.shape[0], []
        for k, norm, net in zip(self.histories, self.own_norms, self.nets, strict=True):
            z = norm(self.field_norm.inverse(recent[:, self.history - k :].flatten(0, 1)))
            terms.append(torch.sigmoid(net(z.unflatten(0, (n, k)), goal)))
        if len(terms) == 1:  # a single head: its own sigmoid, bit for bit
            return terms[0]
        p = sum(v * q.double() for v, q in zip(self.weights, terms, strict=True))
        return p.clamp(0.0, 1.0)  # Σ v_i = 1 up to rounding


def load_progress_head(path: Path, config, field_norm: LatentNormalizer) -> ProgressHead | None:
    """The head in checkpoint `path`/progress, or None if it has none; CheckpointError if it
    is unreadable or was made on other encoders, another grid or other latents."""
    d = Path(path) / DIR
    if not d.is_dir():
        return None
    try:
        meta = json.loads((d / META).read_text())
        tensors = load_file(str(d / WEIGHTS))
    except Exception as e:  # safetensors raises its own error type
        raise CheckpointError(f"{d}: unreadable progress head ({type(e).__name__}: {e})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{d}: unreadable progress head ({META} is not an object)")
    if not config.use_language:  # the engine's goal is zeros: the head would read no task
        raise CheckpointError(f"{d}: a model trained without language cannot carry a progress head")
    vision, language = meta.get("vision"), meta.get("language")
    if not isinstance(vision, dict) or not isinstance(language, dict):
        raise CheckpointError(f"{d}: unreadable progress head ({META} lacks its encoders)")
    mine = {
        "kind": "progress",
        "vision": config.vision.id,
        "language": config.language.id,
        "latent_shape": list(config.latent_shape),
        "fps": config.fps,
    }
    theirs = {
        "kind": meta.get("kind"),
        "vision": vision.get("id"),
        "language": language.get("id"),
        "latent_shape": meta.get("latent_shape"),
        "fps": meta.get("fps"),
    }
    options = (vision.get("options"), language.get("options"))
    theirs_vision = EncoderSpec(str(vision.get("id")), options=dict(vision.get("options") or {}))
    space = (theirs_vision.latent_options(), language.get("options"))
    if theirs != mine or space != (config.vision.latent_options(), config.language.options):
        raise CheckpointError(
            f"{d}: a progress head must be a `d2r train-baseline --kind progress` checkpoint on "
            f"the model's encoders and grid ({mine}, encoder options "
            f"{(config.vision.options, config.language.options)}); it has {theirs}, {options}"
        )
    span = context_span(config.history, config.history_stride, config.horizon)
    if "members" in meta:
        _check_members(d, meta, span)
    history = meta.get("history")
    if isinstance(history, bool) or not isinstance(history, int) or not 1 <= history <= span:
        raise CheckpointError(
            f"{d}: a progress head's history must be 1..{span} grid latents (the model's "
            f"context span, what a resumed session replays); it has {history!r}"
        )
    try:
        return ProgressHead({**meta, "text_dim": config.text_dim}, tensors, field_norm)
    except (RuntimeError, KeyError, TypeError, ValueError, AttributeError) as e:
        raise CheckpointError(
            f"{d}: progress head weights do not match its baseline.json ({e})"
        ) from None


def _check_members(d: Path, meta: dict, span: int) -> None:
    """A mixture's members (baselines.mixture): 1..8 entries, weights finite, positive and
    summing to 1, histories 1..span with the mixture's history their maximum."""
    members = meta["members"]
    if not isinstance(members, list) or not 1 <= len(members) <= 8:
        raise CheckpointError(f"{d}: a mixture head's members must be a list of 1..8 heads")
    weights, histories = [], []
    for m in members:
        w, h = (m.get("weight"), m.get("history")) if isinstance(m, dict) else (None, None)
        if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0 < w <= 1:
            raise CheckpointError(f"{d}: a mixture member's weight must be in (0, 1]; got {w!r}")
        if isinstance(h, bool) or not isinstance(h, int) or not 1 <= h <= span:
            raise CheckpointError(
                f"{d}: a mixture member's history must be 1..{span} grid latents; got {h!r}"
            )
        weights.append(float(w))
        histories.append(h)
    if abs(sum(weights) - 1.0) > 1e-9 or meta.get("history") != max(histories):
        raise CheckpointError(
            f"{d}: a mixture's weights must sum to 1 and its history be its members' largest; "
            "rebuild it with `d2r mix-heads`"
        )
