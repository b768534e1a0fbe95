"""The reward engine: frozen encoders + EMA field + normaliser + frozen noise, and the three
model operations everything else is built from (encode, predict, readout).

The offline scorer (`RewardModel`) and the gRPC server both call these, batched however
they like: every operation is batch-invariant, so a frame's reward does not depend on what
it was batched with (determinism is an API).
"""

from __future__ import annotations

import contextlib
import logging
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Sequence

import numpy as np
import torch

from dream2reward.encoders import LanguageEncoder, VisualEncoder
from dream2reward.graphs import ShapeGraphs
from dream2reward.model.calibration import Calibration
from dream2reward.model.config import ModelConfig
from dream2reward.model.field import VelocityField
from dream2reward.model.flow import euler_integrate, euler_times
from dream2reward.model.normalizer import LatentNormalizer
from dream2reward.model.reward import RewardTerms, alignment_reward
from dream2reward.model.target import FlowTarget
from dream2reward.numerics import (
    CHUNK,
    CallRunner,
    RowSizes,
    fixed_chunks,
    probe_row_sizes,
    split_rows,
)

log = logging.getLogger(__name__)

# call sizes batch invariance is probed at: the field up to the worker's default max batch;
# the encoder (dearer to probe, ~6 ms a row) up to 8, where its per-frame cost has levelled
FIELD_PROBE_ROWS = 32
ENCODER_PROBE_ROWS = 8


def _sizes_used(sizes: RowSizes) -> range:
    return range(sizes.lo, sizes.hi + 1)


class LRUCache:
    """A small thread-safe least-recently-used map (the model lanes share the engine)."""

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
    ):
        self.config = config
        # Intra-op threads for every model call (see `pinned`): rewards are bitwise
        # reproducible for a given count, so offline scoring and the server share a default.
        self.threads = threads
        self.field = field.eval()
        for p in self.field.parameters():
            p.requires_grad_(False)
        self.normalizer = normalizer.eval()
        self.noise = noise  # frozen x_0, (C, h, w)
        self.target = (target or FlowTarget(config.target, config.offsets)).eval()
        self._x0 = (config.noise_scale * noise).contiguous()  # the sampler's start
        self.vision = vision
        self.language = language
        self.calibration = calibration or Calibration()
        # traced (GIL-free) network calls, bitwise equal to eager (see graphs.ShapeGraphs)
        self._features = ShapeGraphs(vision, "features", graphs and vision.traceable)
        self._trunk = ShapeGraphs(self.field, "trunk", graphs)
        self._sizes: dict[tuple[str, int], RowSizes] = {}  # (network, threads) -> call sizes
        self._probe_lock = threading.Lock()
        self._goals = LRUCache(goal_cache_size)  # text -> g
        self._schedules = LRUCache(goal_cache_size)  # g bytes -> FiLM rows of every Euler step

    @contextlib.contextmanager
    def pinned(self):
        """Run torch with `threads` intra-op threads, restoring the caller's count after.

        CPU kernels split their reductions by thread count, so the count is part of the
        numerics. One thread is also the fast choice on small CPUs, where intra-op threads
        compete with the server's gRPC and decoding threads (3x throughput on 2 cores)."""
        before = torch.get_num_threads()
        if before != self.threads:
            torch.set_num_threads(self.threads)
        try:
            yield
        finally:
            if before != self.threads:
                torch.set_num_threads(before)

    @torch.no_grad()
    def goal(self, text: str) -> torch.Tensor:
        """Goal embedding g (D_g,), cached by text (LRU). Zeros when language is disabled."""
        if not self.config.use_language:
            return torch.zeros(self.config.text_dim)

        def embed() -> torch.Tensor:
            with self.pinned():
                return self.language.embed_one(text)

        return self._goals.get(text, embed)

    @torch.no_grad()
    def encode(
        self, frames: Sequence[np.ndarray], run_calls: CallRunner | None = None
    ) -> torch.Tensor:
        """N uint8 RGB frames (any sizes) -> normalised latents n(z) (N, C, h, w).

        `run_calls` may run the encoder calls of a large batch on several threads (each must
        use `pinned` and no_grad); rows are call-size invariant, so the latents are the same."""
        if len(frames) == 0:
            return torch.empty(0, *self.config.latent_shape)
        with self.pinned():
            pixels = self.vision.preprocess(frames)
            z = split_rows(self._features, pixels, self.encoder_sizes(), run_calls)
            return self.normalizer(z)

    @torch.no_grad()
    def predict(self, history: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
        """Predicted endpoint ẑ^+ for contexts (N, H, C, h, w) and goals (N, D_g) at κ = h:
        the flow's x_1 from noise_scale · x_0, mapped back by the flow target."""
        cfg = self.config
        n = len(history)
        if n == 0:
            return torch.empty(0, *cfg.latent_shape)
        with self.pinned():
            film = torch.stack([self.schedule(g) for g in goal])  # (N, steps, depth, 4W)

            def run(idx: torch.Tensor) -> torch.Tensor:
                m, hist, f = len(idx), history[idx], film[idx]
                x0 = self._x0.expand(m, *self._x0.shape).contiguous()
                x1 = euler_integrate(lambda x, k: self._trunk(x, hist, f[:, k]), x0, cfg.ode_steps)
                return self.target.decode(x1, hist[:, -1], torch.full((m,), cfg.horizon))

            return split_rows(run, torch.arange(n), self.field_sizes())

    @torch.no_grad()
    def warm_up(self) -> None:
        """Probe the call sizes and trace every network at each size it will be called at, so
        no request pays for it (a server does this before it reports SERVING)."""
        cfg = self.config
        frame = np.zeros((64, 64, 3), np.uint8)
        for n in _sizes_used(self.encoder_sizes()):
            self.encode([frame] * n)
        hist = torch.zeros(1, cfg.history, *cfg.latent_shape)
        goal = self.goal("warm up")[None]
        for n in _sizes_used(self.field_sizes()):
            self.predict(hist.expand(n, *hist.shape[1:]), goal.expand(n, -1))
        z = torch.zeros(1, *cfg.latent_shape)
        self.readout(z, z, z)

    def field_sizes(self) -> RowSizes:
        """Field call sizes whose rows are bitwise independent of the call size on this
        machine at this thread count (probed once on one Euler step; dream2reward.numerics)."""
        cfg, f = self.config, self.field

        def probe(n: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
            return (
                torch.randn(n, *cfg.latent_shape, generator=g),
                torch.randn(n, cfg.history, *cfg.latent_shape, generator=g),
                torch.randn(n, len(f.blocks), 4 * f.cfg.width, generator=g),
            )

        return self._verified_sizes("field", f.trunk, probe, FIELD_PROBE_ROWS)

    def encoder_sizes(self) -> RowSizes:
        """Encoder call sizes verified the same way (on random pixels of the input shape);
        fixed pairs for encoders too large to probe at load (`VisualEncoder.probe_sizes`)."""
        if not self.vision.probe_sizes:
            return RowSizes(CHUNK, CHUNK)

        def probe(n: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
            shape = self.vision.preprocess([np.zeros((8, 8, 3), np.uint8)]).shape[1:]
            return (torch.randn(n, *shape, generator=g),)

        return self._verified_sizes("encoder", self.vision.features, probe, ENCODER_PROBE_ROWS)

    def _verified_sizes(
        self,
        name: str,
        fn: Callable[..., torch.Tensor],
        probe: Callable[[int, torch.Generator], tuple[torch.Tensor, ...]],
        max_rows: int,
    ) -> RowSizes:
        key = (name, self.threads)
        known = self._sizes.get(key)  # every encode / predict call asks: no lock once known
        if known is not None:
            return known
        with self._probe_lock:
            if key not in self._sizes:
                with self.pinned():
                    sizes = probe_row_sizes(
                        fn, probe(max_rows + 1, torch.Generator().manual_seed(0)), max_rows
                    )
                log.info(
                    "%s calls of %d..%d rows are batch-invariant here", name, sizes.lo, sizes.hi
                )
                self._sizes[key] = sizes
            return self._sizes[key]

    @torch.no_grad()
    def schedule(self, goal: torch.Tensor) -> torch.Tensor:
        """FiLM rows (steps, depth, 4W) of goal g (D_g,) at κ = h for every Euler time τ_k.

        They depend on (τ_k, κ, g) only, so each goal's schedule is computed once; the field's
        modulation is row-wise, so this is bitwise what the field computes inside a batch."""
        cfg = self.config

        def make() -> torch.Tensor:
            taus = torch.tensor(euler_times(cfg.ode_steps))
            kappa = torch.full((cfg.ode_steps,), cfg.horizon, dtype=torch.long)
            with self.pinned():
                return self.field.modulation(taus, kappa, goal.expand(cfg.ode_steps, -1))

        return self._schedules.get(goal.numpy().tobytes(), make)

    @torch.no_grad()
    def readout(self, z_t: torch.Tensor, z_start: torch.Tensor, x1: torch.Tensor) -> RewardTerms:
        """Reward terms for candidates u = z_t - z_{t-h} against v = x_1 - z_{t-h}, on
        fixed pairs (the row reductions are shape-sensitive too)."""
        cfg = self.config
        rows = torch.stack([z_t, z_start, x1], dim=1)  # (N, 3, C, h, w)

        def run(r: torch.Tensor) -> torch.Tensor:
            t = alignment_reward(r[:, 0] - r[:, 1], r[:, 2] - r[:, 1], cfg.reward, cfg.readout)
            return torch.stack([t.raw, t.angular, t.magnitude, t.log_ratio], dim=1)

        with self.pinned():
            out = fixed_chunks(run, rows)
        return RewardTerms(
            raw=out[:, 0], angular=out[:, 1], magnitude=out[:, 2], log_ratio=out[:, 3]
        )
