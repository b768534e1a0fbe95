"""What every baseline shares: frozen encoders, grid latents, a checkpoint format, and the
per-frame scoring loop that fills `EpisodeScores` (native output in `raw`; the alignment
components do not exist for baselines and stay NaN)."""

from __future__ import annotations

import contextlib
import io
import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from dream2reward.encoders import EncoderSpec, build_language, build_visual
from dream2reward.foundations.errors import CheckpointError
from dream2reward.model import progress_head
from dream2reward.model.grid import GridClock
from dream2reward.model.normalizer import LatentNormalizer
from dream2reward.model.reward_model import EpisodeInput
from dream2reward.model.scores import EpisodeScores
from dream2reward.training.latent_cache import grid_latents

# one format: a checkpoint's progress head (model.progress_head) is a progress baseline
BASELINE_FILE, WEIGHTS_FILE = progress_head.META, progress_head.WEIGHTS
FILES = (BASELINE_FILE, WEIGHTS_FILE)  # what a baseline checkpoint is (`checkpoint.digest`)


class BaselineScorer:
    """Base class: subclasses implement `grid_scores(latents (K, C, h, w), task) -> (K,)`."""

    kind = "baseline"
    threads = None  # runs at torch's thread count (pins none, unlike RewardModel)

    def __init__(self, meta: dict, tensors: dict[str, torch.Tensor], path: Path | None = None):
        self.meta, self.path = meta, path
        self.vision_spec = EncoderSpec.from_dict(meta["vision"])
        self.language_spec = EncoderSpec.from_dict(meta["language"])
        self.fps = float(meta["fps"])
        with contextlib.redirect_stdout(io.StringIO()):
            self.vision = build_visual(self.vision_spec)
        self.language = build_language(self.language_spec)
        self.normalizer = LatentNormalizer(int(meta["channels"]))
        self.normalizer.load_state_dict(
            {"mean": tensors["normalizer.mean"], "std": tensors["normalizer.std"]}
        )
        self.name = meta.get("name", self.kind)

    def inference_settings(self) -> dict:
        """Empty: a baseline's scores depend on its checkpoint alone (RewardModel has some)."""
        return {}

    @classmethod
    def load(cls, path: str | Path) -> BaselineScorer:
        from dream2reward.baselines.goal_similarity import GoalSimilarity
        from dream2reward.baselines.progress import ProgressRegression

        path = Path(path)
        try:
            meta = json.loads((path / BASELINE_FILE).read_text())
            tensors = load_file(str(path / WEIGHTS_FILE))
        except (OSError, ValueError) as e:
            raise CheckpointError(f"{path}: unreadable baseline checkpoint ({e})") from None
        if "members" in meta:
            raise CheckpointError(
                f"{path}: a mixture of progress heads (`d2r mix-heads`) is served as a model "
                "checkpoint's progress/, not scored alone; evaluate the model that carries it, "
                "or score its members"
            )
        kinds = {c.kind: c for c in (ProgressRegression, GoalSimilarity)}
        if meta.get("kind") not in kinds:
            raise CheckpointError(f"{path}: unknown baseline kind {meta.get('kind')!r}")
        return kinds[meta["kind"]](meta, tensors, path)

    def grid_scores(self, latents: torch.Tensor, task: str) -> np.ndarray:
        raise NotImplementedError

    @torch.no_grad()
    def score_episodes(
        self, episodes: Sequence[EpisodeInput], batch_size: int = 64
    ) -> list[EpisodeScores]:
        out = []
        for e in episodes:
            frames = np.asarray(e.frames)
            ts = (
                np.asarray(e.timestamps, dtype=np.float64)
                if e.timestamps is not None
                else np.arange(len(frames), dtype=np.float64) / (e.fps or self.fps)
            )
            clock = GridClock(self.fps)
            steps = np.array([-1 if p.step is None else p.step for p in map(clock.place, ts)])
            z = self.normalizer(grid_latents(self.vision, frames, ts, self.fps, batch_size))
            q = self.grid_scores(z, e.task)  # (K,) one per grid step
            on = steps >= 0
            raw = np.full(len(frames), np.nan)
            raw[on] = q[steps[on]]
            out.append(EpisodeScores.native(e.task, ts, steps, np.isfinite(raw), raw))
        return out


def save_baseline(
    path: str | Path, meta: dict, normalizer: LatentNormalizer, tensors: dict[str, torch.Tensor]
) -> Path:
    """Write a baseline checkpoint (BASELINE_FILE + weights) that BaselineScorer.load reads."""
    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    tensors = {**tensors, "normalizer.mean": normalizer.mean, "normalizer.std": normalizer.std}
    save_file({k: v.contiguous() for k, v in tensors.items()}, str(path / WEIGHTS_FILE))
    (path / BASELINE_FILE).write_text(json.dumps(meta, indent=1))
    return path


def encoders_meta(
    vision: EncoderSpec, language: EncoderSpec, fps: float, latent_shape: Sequence[int]
) -> dict:
    """What a baseline records of the encoders and grid it was trained on."""
    return {
        "vision": vision.to_dict(),
        "language": language.to_dict(),
        "fps": fps,
        "channels": int(latent_shape[0]),
        "latent_shape": [int(n) for n in latent_shape],
    }
