"""The reward engine: frozen encoders + EMA field + normaliser + frozen noise, and the three
model operations everything else is built from (encode, predict, readout).

`Engine` is the interface the rest of the code base holds an engine by (the serving layer
knows nothing else of the model); `RewardEngine` is the implementation. The offline scorer
(`RewardModel`) and the gRPC server both call it, batched however they like: every
operation is batch-invariant (dream2reward.foundations.batch_invariance), so a frame's
reward does not depend on what it was batched with (determinism is an API).
"""

from __future__ import annotations

import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence
from typing import Protocol

import numpy as np
import torch

from dream2reward.encoders import LanguageEncoder, VisualEncoder
from dream2reward.foundations.batch_invariance import (
    FrameEncoder,
    InvariantNetwork,
    Numerics,
    RowSizes,
    fixed_chunks,
)
from dream2reward.model.calibration import Calibration
from dream2reward.model.config import ModelConfig
from dream2reward.model.familiarity import Familiarity
from dream2reward.model.field import VelocityField
from dream2reward.model.flow import euler_integrate, euler_times
from dream2reward.model.normalizer import LatentNormalizer
from dream2reward.model.progress_head import ProgressHead
from dream2reward.model.reward import RewardTerms, alignment_reward, with_progress
from dream2reward.model.target import FlowTarget

log = logging.getLogger(__name__)

# the field's call sizes are probed up to the server's default max batch
FIELD_PROBE_ROWS = 32


class Engine(Protocol):
    """A loaded reward model as its callers see it: three batch-invariant operations and what
    describes them. Every method may be called from any thread."""

    config: ModelConfig
    calibration: Calibration
    familiarity: Familiarity | None  # φ_t of each scored frame (None: NaN)
    # intra-op threads of every model call; part of the numerics (settable before serving)
    threads: int

    def goal(self, text: str) -> torch.Tensor:
        """Goal embedding g (D_g,) of a task text."""
        ...

    def encode(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        """N uint8 RGB frames (any sizes) -> normalised latents (N, C, h, w)."""
        ...

    def predict(self, history: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Contexts (N, H, C, h, w) and goals (N, D_g) -> predicted endpoints x_1 (N, C, h, w)."""
        ...

    def readout(
        self,
        z_t: torch.Tensor,
        z_start: torch.Tensor,
        x1: torch.Tensor,
        recent: torch.Tensor | None = None,
        goal: torch.Tensor | None = None,
    ) -> RewardTerms:
        """Reward terms of the transitions z_start -> z_t against the predictions x_1; with a
        progress head, p_t of the H_p newest latents `recent` and `goal`, and raw r_t + w·p_t."""
        ...

    @property
    def progress_history(self) -> int:
        """H_p, the newest grid latents the progress head reads (0: no head)."""
        ...

    def field_sizes(self) -> RowSizes:
        """Batch-invariant call sizes of the field here (reported to clients)."""
        ...

    def encoder_sizes(self) -> RowSizes:
        """Batch-invariant call sizes of the visual encoder here."""
        ...

    @property
    def input_size(self) -> int:
        """Side of the square frames the encoder reads (0 if it has none); clients downscale."""
        ...

    def warm_up(self) -> None:
        """Probe call sizes and trace every network at each size it will be called at."""
        ...


class LRUCache:
    """A small thread-safe least-recently-used map (several threads share the engine)."""

    def __init__(self, size: int):
        self.size = size
        self._items: OrderedDict = OrderedDict()
        self._lock = threading.Lock()

    def get(self, key: Hashable, make: Callable[[], torch.Tensor]) -> torch.Tensor:
        with self._lock:
            if key in self._items:
                self._items.move_to_end(key)
                return self._items[key]
        value = make()  # outside the lock: a concurrent miss computes the same value
        with self._lock:
            self._items[key] = value
            while len(self._items) > self.size:
                self._items.popitem(last=False)
        return value


class RewardEngine:
    def __init__(
        self,
        config: ModelConfig,
        field: VelocityField,
        normalizer: LatentNormalizer,
        noise: torch.Tensor,
        vision: VisualEncoder,
        language: LanguageEncoder,
        calibration: Calibration | None = None,
        goal_cache_size: int = 1024,
        threads: int = 1,
        graphs: bool = True,
        target: FlowTarget | None = None,
        progress: ProgressHead | None = None,
        familiarity: Familiarity | None = None,
    ):
        self.config = config
        self.field = field.eval()
        for p in self.field.parameters():
            p.requires_grad_(False)
        self.normalizer = normalizer.eval()
        self.noise = noise  # frozen x_0, (C, h, w)
        self.target = (target or FlowTarget(config.target, config.offsets)).eval()
        self._x0 = (config.noise_scale * noise).contiguous()  # the sampler's start
        self.vision = vision
        self.language = language
        self.progress = progress  # p_t (model.progress_head); None: the paper's reward alone
        self.familiarity = familiarity  # φ_t (model.familiarity); None: not fitted, NaN
        self.calibration = calibration or Calibration()
        # the thread count every call runs at: offline scoring and the server share a default
        self.numerics = Numerics(threads)
        self.frames = FrameEncoder(vision, self.numerics, graphs)  # frames -> raw latents
        self.trunk = InvariantNetwork(
            "field", self.field, "trunk", self.numerics, self._field_probe, FIELD_PROBE_ROWS, graphs
        )
        self._goals = LRUCache(goal_cache_size)  # text -> g
        self._schedules = LRUCache(goal_cache_size)  # g bytes -> FiLM rows of every Euler step

    @property
    def threads(self) -> int:
        return self.numerics.threads

    @threads.setter
    def threads(self, n: int) -> None:
        self.numerics.threads = n

    @property
    def input_size(self) -> int:
        return int(getattr(self.vision, "image_size", 0))

    @torch.no_grad()
    def goal(self, text: str) -> torch.Tensor:
        """Goal embedding g (D_g,), cached by text (LRU). Zeros when language is disabled."""
        if not self.config.use_language:
            return torch.zeros(self.config.text_dim)

        def embed() -> torch.Tensor:
            with self.numerics.pinned():
                return self.language.embed_one(text)

        return self._goals.get(text, embed)

    @torch.no_grad()
    def encode(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        """N uint8 RGB frames (any sizes) -> normalised latents n(z) (N, C, h, w)."""
        if len(frames) == 0:
            return torch.empty(0, *self.config.latent_shape)
        return self.normalizer(self.frames(frames))  # elementwise: any thread count

    @torch.no_grad()
    def predict(self, history: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Predicted endpoint ẑ^+ for contexts (N, H, C, h, w) and goals (N, D_g) at κ = h:
        the flow's x_1 from noise_scale · x_0, mapped back by the flow target."""
        cfg = self.config
        n = len(history)
        if n == 0:
            return torch.empty(0, *cfg.latent_shape)
        with self.numerics.pinned():
            film = torch.stack([self.schedule(g) for g in goal])  # (N, steps, depth, 4W)

            def run(idx: torch.Tensor) -> torch.Tensor:  # one verified call's rows
                m, hist, f = len(idx), history[idx], film[idx]
                x0 = self._x0.expand(m, *self._x0.shape).contiguous()
                trunk = self.trunk.graph
                x1 = euler_integrate(lambda x, k: trunk(x, hist, f[:, k]), x0, cfg.ode_steps)
                return self.target.decode(x1, hist[:, -1], torch.full((m,), cfg.horizon))

            return self.trunk.map(run, torch.arange(n))

    @property
    def progress_history(self) -> int:
        return 0 if self.progress is None else self.progress.history

    @torch.no_grad()
    def readout(
        self,
        z_t: torch.Tensor,
        z_start: torch.Tensor,
        x1: torch.Tensor,
        recent: torch.Tensor | None = None,
        goal: torch.Tensor | None = None,
    ) -> RewardTerms:
        """Reward terms for candidates u = z_t - z_{t-h} against v = x_1 - z_{t-h}, on
        fixed pairs (the row reductions are shape-sensitive too); with a progress head, p_t of
        `recent` (N, H_p, C, h, w) and `goal` (N, D_g), and raw r_t + w·p_t."""
        cfg = self.config
        rows = torch.stack([z_t, z_start, x1], dim=1)  # (N, 3, C, h, w)

        def run(r: torch.Tensor) -> torch.Tensor:
            t = alignment_reward(r[:, 0] - r[:, 1], r[:, 2] - r[:, 1], cfg.reward, cfg.readout)
            return torch.stack([t.raw, t.angular, t.magnitude, t.log_ratio], dim=1)

        with self.numerics.pinned():
            out = fixed_chunks(run, rows)
            raw, p = out[:, 0], None
            if self.progress is not None:
                if recent is None or goal is None:
                    raise ValueError("a model with a progress head reads out with recent, goal")
                head = self.progress
                p = fixed_chunks(lambda i: head(recent[i], goal[i]), torch.arange(len(rows)))
                p = p.double()
                if cfg.progress_weight:
                    raw = with_progress(raw, p, cfg.progress_weight)
            phi = None if self.familiarity is None else self.familiarity(z_t)
        return RewardTerms(
            raw=raw,
            angular=out[:, 1],
            magnitude=out[:, 2],
            log_ratio=out[:, 3],
            progress=p,
            familiarity=phi,
        )

    @torch.no_grad()
    def schedule(self, goal: torch.Tensor) -> torch.Tensor:
        """FiLM rows (steps, depth, 4W) of goal g (D_g,) at κ = h for every Euler time τ_k.

        They depend on (τ_k, κ, g) only, so each goal's schedule is computed once; the field's
        modulation is row-wise, so this is bitwise what the field computes inside a batch."""
        cfg = self.config

        def make() -> torch.Tensor:
            taus = torch.tensor(euler_times(cfg.ode_steps))
            kappa = torch.full((cfg.ode_steps,), cfg.horizon, dtype=torch.long)
            with self.numerics.pinned():
                return self.field.modulation(taus, kappa, goal.expand(cfg.ode_steps, -1))

        return self._schedules.get(goal.numpy().tobytes(), make)

    def field_sizes(self) -> RowSizes:
        return self.trunk.sizes()

    def encoder_sizes(self) -> RowSizes:
        return self.frames.sizes()

    def _field_probe(self, n: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
        """Random rows for one Euler step of the field: (x, history, FiLM rows)."""
        cfg, f = self.config, self.field
        return (
            torch.randn(n, *cfg.latent_shape, generator=g),
            torch.randn(n, cfg.history, *cfg.latent_shape, generator=g),
            torch.randn(n, len(f.blocks), 4 * f.cfg.width, generator=g),
        )

    @torch.no_grad()
    def warm_up(self) -> None:
        """Probe the call sizes and trace every network at each size it will be called at, so
        no request pays for it (a server does this before it reports SERVING)."""
        cfg = self.config
        frame = np.zeros((64, 64, 3), np.uint8)
        enc = self.encoder_sizes()
        for n in range(enc.lo, enc.hi + 1):
            self.encode([frame] * n)
        hist = torch.zeros(1, cfg.history, *cfg.latent_shape)
        goal = self.goal("warm up")[None]
        field = self.field_sizes()
        for n in range(field.lo, field.hi + 1):
            self.predict(hist.expand(n, *hist.shape[1:]), goal.expand(n, -1))
        z = torch.zeros(1, *cfg.latent_shape)
        recent = torch.zeros(1, self.progress_history, *cfg.latent_shape)
        self.readout(z, z, z, recent, goal)
