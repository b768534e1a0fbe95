"""`RewardModel`: the offline scorer and the public entry point of the model package.

    from dream2reward import RewardModel
    model = RewardModel.load()                 # the embedded default model
    scores = model.score_episode(frames, "open the door", fps=20)
    scores.raw, scores.valid                   # per input frame

Frames given without fps or timestamps are taken to be on the model's own grid.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np
import torch

from dream2reward.data.episode import check_frames, uniform_timestamps
from dream2reward.encoders import EncoderSpec, build_language, build_visual
from dream2reward.foundations.errors import EncoderMismatchError, InputError
from dream2reward.model import reward_identity
from dream2reward.model.calibration import Calibration
from dream2reward.model.checkpoint import inference_config, load_weights
from dream2reward.model.config import ModelConfig
from dream2reward.model.context import context_span
from dream2reward.model.engine import RewardEngine
from dream2reward.model.episode_state import Context, EpisodeState, Transition
from dream2reward.model.familiarity import Familiarity
from dream2reward.model.scores import EpisodeScores


def default_model_path() -> Path:
    return Path(str(resources.files("dream2reward") / "assets" / "default_model"))


log = logging.getLogger(__name__)


@dataclass(frozen=True)
class EpisodeInput:
    """One episode to score: frames plus either fps or per-frame timestamps (or neither)."""

    frames: np.ndarray
    task: str
    fps: float | None = None
    timestamps: np.ndarray | None = None


# the longest pause between two frames an offline episode may have: every skipped grid step is
# filled with an interpolated latent, so this bounds the work one timestamp can cause
MAX_GAP_S = 60.0


class RewardModel:
    def __init__(
        self,
        engine: RewardEngine,
        path: Path | None = None,
        meta: dict | None = None,
        max_gap_s: float = MAX_GAP_S,
        overrides: dict | None = None,
    ):
        self.engine = engine
        self.path = path
        self.meta = meta or {}
        self.max_gap_s = max_gap_s
        # inference settings changed from the checkpoint's own at load, as in effect
        self.overrides = dict(overrides or {})

    @property
    def config(self) -> ModelConfig:
        return self.engine.config

    def inference_settings(self) -> dict:
        """The inference settings its rewards are made with (ModelConfig.inference_settings)."""
        return self.config.inference_settings()

    @property
    def threads(self) -> int:
        """The intra-op thread count every model call runs at (part of the numerics)."""
        return self.engine.threads

    @classmethod
    def load(
        cls,
        path: str | Path | None = None,
        vision: EncoderSpec | None = None,
        language: EncoderSpec | None = None,
        threads: int = 1,
        graphs: bool = True,
        inference: dict | None = None,
    ) -> RewardModel:
        """Load a checkpoint directory (default: the embedded default model).

        `vision` / `language` may point a plug-in encoder at a local directory on this
        machine; its id and options must match the checkpoint's or EncoderMismatchError.
        `threads`: torch intra-op threads for every model call (the server's default too);
        rewards are bitwise reproducible for a given count. `graphs`: run the networks as
        TorchScript traces (same numbers as eager, faster; see foundations.batch_invariance).
        `inference` overrides inference-only settings (ModelConfig.with_inference), e.g.
        {"eps_num": 1e-6} for the paper's stabiliser.
        """
        path = Path(path) if path is not None else default_model_path()
        w = load_weights(path)
        cfg = inference_config(w.config, inference)
        calibration = _calibration_for(path, w.calibration, w.config, cfg)
        span = context_span(cfg.history, cfg.history_stride, cfg.horizon)
        if w.progress is not None and w.progress.history > span:  # `--set horizon=` shrank it
            raise InputError(
                f"horizon {cfg.horizon} keeps {span} grid latents a stream, and {path}'s "
                f"progress head reads {w.progress.history}: choose a horizon of at least "
                f"{w.progress.history - span + cfg.horizon} (trained offsets {list(cfg.offsets)})"
            )
        if cfg.progress_weight and w.progress is None:
            raise InputError(
                f"progress_weight {cfg.progress_weight} needs a progress head, and {path} has "
                f"none: copy a `d2r train-baseline --kind progress` checkpoint (on this model's "
                f"encoders) to {path}/progress, or leave progress_weight at 0"
            )
        vspec = _resolve(cfg.vision, vision, "visual")
        lspec = _resolve(cfg.language, language, "language")
        with contextlib.redirect_stdout(io.StringIO()):  # silence third-party load banners
            venc, lenc = build_visual(vspec), build_language(lspec)
        if tuple(venc.latent_shape) != tuple(cfg.latent_shape):
            raise EncoderMismatchError(
                f"visual encoder gives latents {venc.latent_shape}, checkpoint expects "
                f"{cfg.latent_shape}; load it with the encoder it was trained with"
            )
        if lenc.dim != cfg.text_dim:
            raise EncoderMismatchError(
                f"language encoder gives {lenc.dim}-d embeddings, checkpoint expects "
                f"{cfg.text_dim}; load it with the encoder it was trained with"
            )
        engine = RewardEngine(
            cfg,
            w.field,
            w.normalizer,
            w.noise,
            venc,
            lenc,
            calibration,
            threads=threads,
            graphs=graphs,
            target=w.target,
            progress=w.progress,
            familiarity=Familiarity.load(path),
        )
        served = cfg.inference_settings()
        changed = {k: served[k] for k in w.config.changed_settings(cfg)}
        return cls(engine, path, w.meta, overrides=changed)

    def score_episode(
        self,
        frames: np.ndarray,
        task: str,
        fps: float | None = None,
        timestamps: np.ndarray | None = None,
    ) -> EpisodeScores:
        return self.score_episodes([EpisodeInput(frames, task, fps, timestamps)])[0]

    @torch.no_grad()
    def score_episodes(
        self, episodes: Sequence[EpisodeInput], batch_size: int = 64
    ) -> list[EpisodeScores]:
        """Score many episodes at once: frames of all episodes are encoded together and all
        field integrations run in shared batches of `batch_size`."""
        eng, cfg = self.engine, self.config
        preps = [self._prepare(e) for e in episodes]
        # 1. encode every on-grid frame of every episode, in shared batches
        jobs = [(i, j) for i, p in enumerate(preps) for j in p.on_grid]
        latents: dict[tuple[int, int], torch.Tensor] = {}
        for b in range(0, len(jobs), batch_size):
            chunk = jobs[b : b + batch_size]
            z = eng.encode([preps[i].frames[j] for i, j in chunk])  # sizes may differ
            latents.update(zip(chunk, z, strict=True))
        # 2. replay each episode through the same state machine the server uses
        requests: list[tuple[int, Context]] = []  # (episode, a context to integrate)
        readouts: list[tuple[int, int, Transition]] = []  # (episode, frame, its transition)
        for i, p in enumerate(preps):
            state = EpisodeState(cfg, eng.goal(p.task), progress_history=eng.progress_history)
            for j, placement in zip(p.on_grid, p.placements_on_grid, strict=True):
                state.push(placement, latents[(i, j)])
                step = placement.step
                if state.needs_prediction(step):
                    requests.append((i, state.context(step)))
                if state.scorable(step):
                    readouts.append((i, j, state.transition(step)))
        # 3. integrate the field for every target, in shared batches
        x1: dict[tuple[int, int], torch.Tensor] = {}
        for b in range(0, len(requests), batch_size):
            chunk = requests[b : b + batch_size]
            pred = eng.predict(
                torch.stack([c.history for _, c in chunk]), torch.stack([c.goal for _, c in chunk])
            )
            x1.update(zip([(i, c.target) for i, c in chunk], pred, strict=True))
        # 4. read out every scored transition at once
        out = [p.empty_scores() for p in preps]
        if readouts:
            terms = eng.readout(
                torch.stack([t.z_t for _, _, t in readouts]),
                torch.stack([t.z_start for _, _, t in readouts]),
                torch.stack([x1[(i, t.step)] for i, _, t in readouts]),
                torch.stack([t.recent for _, _, t in readouts]),
                torch.stack([t.goal for _, _, t in readouts]),
            )
            for k, (i, j, _) in enumerate(readouts):
                s = out[i]
                s.valid[j] = True
                s.raw[j], s.angular[j] = float(terms.raw[k]), float(terms.angular[k])
                s.magnitude[j], s.log_ratio[j] = (
                    float(terms.magnitude[k]),
                    float(terms.log_ratio[k]),
                )
                if terms.progress is not None:
                    s.progress[j] = float(terms.progress[k])
                if terms.familiarity is not None:
                    s.familiarity[j] = float(terms.familiarity[k])
        for p, s in zip(preps, out, strict=True):
            s.normalized[:] = np.where(s.valid, eng.calibration.apply(p.task, s.raw), np.nan)
        return out

    def placement(self, e: EpisodeInput) -> EpisodeScores:
        """The episode's timestamps and grid steps, validated, with no rewards computed
        (a frame is scorable offline iff grid_step >= h)."""
        return self._prepare(e).empty_scores()

    def _prepare(self, e: EpisodeInput) -> _Prepared:
        frames = np.asarray(e.frames) if not isinstance(e.frames, np.ndarray) else e.frames
        check_frames(frames)
        if not isinstance(e.task, str) or not e.task.strip():
            raise InputError("task must be a non-empty string naming the goal")
        if e.timestamps is not None:
            ts = np.asarray(e.timestamps, dtype=np.float64)
            if ts.shape != (len(frames),):
                raise InputError(f"{len(frames)} frames but timestamps of shape {ts.shape}")
        else:
            ts = uniform_timestamps(len(frames), e.fps or self.config.fps)
        return _Prepared(frames, e.task, ts, self.config, self.max_gap_s)


class _Prepared:
    def __init__(
        self, frames: np.ndarray, task: str, ts: np.ndarray, cfg: ModelConfig, max_gap_s: float
    ):
        self.frames, self.task, self.ts = frames, task, ts
        from dream2reward.model.grid import GridClock

        clock = GridClock(cfg.fps, max_gap=math.floor(max_gap_s * cfg.fps))
        placements = [clock.place(t) for t in ts]
        self.grid_step = np.array([-1 if p.step is None else p.step for p in placements])
        self.on_grid = [j for j, p in enumerate(placements) if p.step is not None]
        self.placements_on_grid = [placements[j] for j in self.on_grid]

    def empty_scores(self) -> EpisodeScores:
        n = len(self.frames)
        nan = lambda: np.full(n, np.nan)  # noqa: E731
        return EpisodeScores(
            self.task,
            self.ts,
            self.grid_step,
            np.zeros(n, bool),
            *(
                nan() for _ in range(7)
            ),  # raw, angular, magnitude, log ratio, normalised, progress, φ
        )


def _resolve(stored: EncoderSpec, given: EncoderSpec | None, kind: str) -> EncoderSpec:
    if given is None:
        return stored
    if given.id != stored.id or any(
        k in given.options and given.options[k] != v for k, v in stored.options.items()
    ):
        raise EncoderMismatchError(
            f"checkpoint was trained with {kind} encoder {stored.id!r} {stored.options}, "
            f"not {given.id!r} {given.options}; pass a matching encoder or retrain"
        )
    return EncoderSpec(stored.id, given.path or stored.path, stored.options)


def _calibration_for(
    path: Path, cal: Calibration, saved: ModelConfig, cfg: ModelConfig
) -> Calibration:
    """A checkpoint's calibration was estimated on the raw reward of its weights, head and
    saved config (`d2r calibrate` writes the settings to config.json first): where the
    checkpoint changed since (model.reward_identity) or `cfg` overrides an inference setting,
    it does not hold, so the model is uncalibrated there (`normalized` NaN, GetModelInfo
    calibrated false)."""
    why = reward_identity.stale(path, cal, saved)
    if why:
        log.warning(why)
        return Calibration()
    changed = saved.changed_settings(cfg)
    if cal.stats and changed:
        log.warning(
            "inference overrides %s change the raw reward, so the checkpoint's calibration "
            "does not hold: normalized rewards are NaN (for normalized rewards, write the "
            "settings into a copy's config.json and run d2r calibrate on it)",
            changed,
        )
        return Calibration()
    return cal
