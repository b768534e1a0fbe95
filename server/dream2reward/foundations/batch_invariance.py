"""Batch invariance: a row's result never depends on what it was batched with.

Why: CPU kernels (oneDNN convolutions, BLAS GEMMs, vectorised reductions) choose their
algorithm and summation order from the tensor shapes and the intra-op thread count, so the
same frame encoded in a batch of 1, 3 or 17 can differ in the last bits, and a reward would
depend on which other sessions shared its micro-batch. This module is the one place that
deals with it: every network call goes through an `InvariantNetwork`, the readout through
`fixed_chunks`, and every caller (server, offline scorer, labelling, latent cache) turns
frames into latents through `FrameEncoder`, the one encode path.

Two ways to make a row depend only on its own input:

- fixed chunks: every call has exactly `CHUNK` rows (the last padded by repeating its final
  row); invariant by construction, and a lone row pays for `CHUNK`. The readout and encoders
  too large to probe at load run this way.
- verified sizes: `probe_row_sizes` runs the network at every size 1..max on probe rows (at
  two offsets) and keeps the range [lo, hi] in which all rows agree bitwise; calls are then
  split into pieces within it (`split_rows`), padded only below lo. Probed once per network
  and thread count, on the machine itself, at first use (`InvariantNetwork.sizes`); if no
  range of two sizes exists, fixed chunks.

The thread count is part of the numerics, so every call of a network runs at its
`Numerics.threads` (`Numerics.pinned`). Networks without data-dependent control flow run as
TorchScript traces, one per input shape (`ShapeGraphs`; a trace made at one row count serves
another where it gives eager's bits there): the same aten kernels as eager,
bitwise (tested), but without Python taking the GIL between ops, so model threads running
side by side do not stall each other.

Guarantee: the same inputs give bitwise-identical rows on the same machine, torch build and
thread count, however they are batched. The call sizes found here and what each piece buys
are in docs/performance.md.
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import warnings
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import torch

log = logging.getLogger(__name__)

# Rows per fixed-chunk call (readout, unprobed encoders, the probe's fallback). Part of the
# numerics: changing it changes rewards in the last bits.
CHUNK = 2
# The encoder is dear to probe (~6 ms a row at 128 px); by 8 rows its per-frame cost has levelled.
ENCODER_PROBE_ROWS = 8

# Probe rows for a network: (n, generator) -> its inputs, each with n rows.
Probe = Callable[[int, torch.Generator], tuple[torch.Tensor, ...]]


@dataclass(frozen=True)
class RowSizes:
    """Call sizes lo..hi (inclusive) that give bitwise the same rows."""

    lo: int
    hi: int

    def pieces(self, n: int) -> list[int]:
        """Sizes of the calls for n rows: within [lo, hi], balanced; below lo, one padded call."""
        if n <= self.hi:
            return [max(n, self.lo)]
        k = math.ceil(n / self.hi)
        base, extra = divmod(n, k)
        if base < self.lo:  # a narrow range: full calls, the last one padded
            return [self.hi] * (n // self.hi) + ([max(n % self.hi, self.lo)] if n % self.hi else [])
        return [base + 1] * extra + [base] * (k - extra)


def split_rows(
    fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, sizes: RowSizes
) -> torch.Tensor:
    """fn applied to x (N, ...) in calls of `sizes.pieces(N)` rows; returns (N, ...)."""
    n = len(x)
    if n == 0:
        raise ValueError("split_rows needs at least one row")
    out, start = [], 0
    for size in sizes.pieces(n):
        part = x[start : start + size]
        if len(part) < size:  # pad by repeating the final row
            part = torch.cat([part, part[-1:].expand(size - len(part), *part.shape[1:])])
        out.append(fn(part))
        start += size
    return torch.cat(out)[:n]


def fixed_chunks(
    fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, chunk: int = CHUNK
) -> torch.Tensor:
    """fn applied to x (N, ...) in calls of exactly `chunk` rows; returns (N, ...)."""
    return split_rows(fn, x, RowSizes(chunk, chunk))


def probe_row_sizes(
    fn: Callable[..., torch.Tensor], inputs: Sequence[torch.Tensor], max_rows: int
) -> RowSizes:
    """Call sizes [lo, hi] ⊆ [1, max_rows] in which `fn`'s rows do not depend on the call size
    or on their position in the call: the smallest lo ≤ 3 (least padding for a lone row) with
    at least two sizes, and the largest hi from it (`inputs` hold at least max_rows + 1 probe
    rows). RowSizes(CHUNK, CHUNK) when no such range exists."""
    with torch.no_grad():
        runs = {
            (off, n): fn(*(t[off : off + n] for t in inputs))
            for off in (0, 1)
            for n in range(1, max_rows + 1)
        }
    for lo in (1, 2, 3):
        if lo >= max_rows:
            break
        ref = {r: runs[(0, max(lo, r + 1))][r] for r in range(max_rows)}
        hi = lo - 1
        for n in range(lo, max_rows + 1):
            if not all(
                torch.equal(runs[(off, n)][j], ref[off + j])
                for off in (0, 1)
                for j in range(n)
                if max(lo, off + j + 1) <= n  # against references from calls of <= n rows
            ):
                break
            hi = n
        if hi > lo:
            return RowSizes(lo, hi)
    return RowSizes(CHUNK, CHUNK)


class Numerics:
    """The intra-op thread count the networks of one engine run at, shared by all of them.

    CPU kernels split their reductions by thread count, so rewards are bitwise reproducible
    for a given count; one thread is also the fast choice on small CPUs, where intra-op
    threads compete with the server's own threads."""

    def __init__(self, threads: int = 1):
        self.threads = threads

    @contextlib.contextmanager
    def pinned(self) -> Iterator[None]:
        """Run torch at `threads` intra-op threads, restoring the caller's count after."""
        before = torch.get_num_threads()
        if before != self.threads:
            torch.set_num_threads(self.threads)
        try:
            yield
        finally:
            if before != self.threads:
                torch.set_num_threads(before)


class ShapeGraphs:
    """A pure tensor method run as TorchScript traces, one per input shape, built on first use
    (or an earlier trace at another row count, checked against eager: `_reuse`).

    A trace records the same aten kernels as eager (tests check bitwise equality) and runs the
    whole network without taking the GIL between ops. `torch.jit.trace` is deprecated in torch
    2.13: if it is unavailable or fails, the method runs eagerly (same numbers, slower), and
    `enabled=False` forces that."""

    def __init__(self, module: torch.nn.Module, method: str, enabled: bool = True):
        self.module, self.method, self.enabled = module, method, enabled
        self.fn: Callable[..., torch.Tensor] = getattr(module, method)
        self._graphs: dict[tuple, Callable[..., torch.Tensor]] = {}
        self._lock = threading.Lock()

    @property
    def traced_shapes(self) -> list[tuple]:
        """The input shapes with a trace so far (made there or reused): ((shape, dtype) of
        each input, ...) per shape."""
        return list(self._graphs)

    def __call__(self, *xs: torch.Tensor) -> torch.Tensor:
        if not self.enabled:
            return self.fn(*xs)
        key = tuple((tuple(x.shape), x.dtype) for x in xs)
        graph = self._graphs.get(key)
        if graph is None:
            with self._lock:
                graph = self._graphs.get(key) or self._trace(key, xs)
        return graph(*xs)

    def _trace(self, key: tuple, xs: tuple[torch.Tensor, ...]) -> Callable[..., torch.Tensor]:
        reused = self._reuse(key, xs)
        if reused is not None:
            self._graphs[key] = reused
            return reused
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # the deprecation notice and tracer hints
                traced = torch.jit.trace_module(self.module, {self.method: xs}, check_trace=False)
            graph = getattr(traced, self.method)
        except Exception as e:  # an untraceable encoder plug-in: run it eagerly
            name = f"{type(self.module).__name__}.{self.method}"
            log.warning("running %s eagerly (tracing failed: %s)", name, e)
            self.enabled = False
            return self.fn
        self._graphs[key] = graph
        return graph

    def _reuse(
        self, key: tuple, xs: tuple[torch.Tensor, ...]
    ) -> Callable[..., torch.Tensor] | None:
        """A trace made at another row count, kept for this one if it gives eager's bits here,
        on seeded random rows and on `xs`. A trace is a fixed sequence of aten ops, so one that
        runs at this row count is the trace this count would record unless the network's code
        branches on its row count: a baked-in count or a branch whose sides differ on these
        rows shows as another shape or other bits, and is traced again. Evidence, not proof: a
        traced network must not branch on its row count (as it must not branch on its data).
        The check is two eager and two traced calls; a new trace builds a TorchScript module
        per submodule (~0.7 s for EfficientNet-Lite0 here), so warm-up traces about once."""
        rest = _trailing(key)
        graphs = {id(g): g for k, g in self._graphs.items() if _trailing(k) == rest}
        g = torch.Generator().manual_seed(0)
        rows = tuple(
            torch.randn(x.shape, generator=g, dtype=x.dtype) if x.is_floating_point() else x
            for x in xs
        )
        for graph in reversed(graphs.values()):  # the newest first
            try:
                if all(bitwise_equal(graph(*ins), self.fn(*ins)) for ins in (rows, xs)):
                    return graph
            except Exception:  # a row count baked into the trace, or eager refusing the rows
                continue
        return None


def _trailing(key: tuple) -> tuple:
    return tuple((shape[1:], dtype) for shape, dtype in key)


def bitwise_equal(a: object, b: object) -> bool:
    """Two tensors with the same shape, dtype and bits (+0 and -0 differ; NaN equals the same
    NaN); False for anything else."""
    if not (isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor)):
        return False
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.is_floating_point():
        bits = {2: torch.int16, 4: torch.int32, 8: torch.int64}[a.element_size()]
        return torch.equal(a.contiguous().view(bits), b.contiguous().view(bits))
    return torch.equal(a, b)


class InvariantNetwork:
    """One network (`module.method`, rows in, rows out) called only at batch-invariant sizes.

    It owns the network's traces (`graph`), its verified call sizes at each thread count
    (`sizes`, probed on first use with rows from `probe`; fixed pairs without a probe) and the
    thread count its calls run at (`numerics`)."""

    def __init__(
        self,
        name: str,
        module: torch.nn.Module,
        method: str,
        numerics: Numerics,
        probe: Probe | None,
        max_rows: int,
        graphs: bool = True,
    ):
        self.name, self.numerics = name, numerics
        self.graph = ShapeGraphs(module, method, graphs)
        self._probe, self._max_rows = probe, max_rows
        self._sizes: dict[int, RowSizes] = {}  # thread count -> call sizes
        self._lock = threading.Lock()

    def sizes(self) -> RowSizes:
        """Call sizes whose rows are bitwise independent of the call size, on this machine at
        the current thread count."""
        threads = self.numerics.threads
        known = self._sizes.get(threads)  # every call asks: no lock once known
        if known is not None:
            return known
        with self._lock:
            if threads not in self._sizes:
                self._sizes[threads] = self._verify()
            return self._sizes[threads]

    def _verify(self) -> RowSizes:
        if self._probe is None:
            return RowSizes(CHUNK, CHUNK)
        with self.numerics.pinned():
            rows = self._probe(self._max_rows + 1, torch.Generator().manual_seed(0))
            sizes = probe_row_sizes(self.graph.fn, rows, self._max_rows)  # eager: same bits
        log.info("%s calls of %d..%d rows are batch-invariant here", self.name, sizes.lo, sizes.hi)
        return sizes

    def map(self, fn: Callable[[torch.Tensor], torch.Tensor], rows: torch.Tensor) -> torch.Tensor:
        """fn over `rows` in calls of verified sizes (fn runs this network on one call's rows;
        the caller pins the threads)."""
        return split_rows(fn, rows, self.sizes())

    @torch.no_grad()
    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        """The network on x (N, ...) in calls of verified sizes, pinned, traced."""
        with self.numerics.pinned():
            return self.map(self.graph, x)


class FrameSource(Protocol):
    """What encoding needs of a visual encoder (dream2reward.encoders.VisualEncoder)."""

    latent_shape: tuple[int, int, int]
    traceable: bool  # `features` may run as a trace (no branch on its data or row count)
    probe_sizes: bool  # cheap enough to probe for verified call sizes; else fixed pairs

    def preprocess(self, frames: Sequence[np.ndarray]) -> torch.Tensor: ...

    def features(self, pixels: torch.Tensor) -> torch.Tensor: ...


class FrameEncoder:
    """uint8 RGB frames of any sizes -> latents (N, C, h, w) float32: the one encode path.

    Each visual encoder has one (`FrameEncoder.of`), so its probe and traces are made once
    per process, whoever encodes: an engine builds its encoder's with its own `Numerics`."""

    ATTR = "_frame_encoder"  # where an encoder keeps its FrameEncoder

    def __init__(self, vision: FrameSource, numerics: Numerics | None = None, graphs: bool = True):
        self.vision = vision
        self.numerics = numerics or Numerics()
        self.network = InvariantNetwork(
            "encoder",
            vision,  # an nn.Module
            "features",
            self.numerics,
            self._probe if vision.probe_sizes else None,
            ENCODER_PROBE_ROWS,
            graphs and vision.traceable,
        )
        vision.__dict__[self.ATTR] = self  # plain attribute: not a submodule, not in state_dict

    @classmethod
    def of(cls, vision: FrameSource) -> FrameEncoder:
        """The encoder's FrameEncoder (made on first use, at one thread, traced)."""
        return vision.__dict__.get(cls.ATTR) or cls(vision)

    def _probe(self, n: int, g: torch.Generator) -> tuple[torch.Tensor, ...]:
        shape = self.vision.preprocess([np.zeros((8, 8, 3), np.uint8)]).shape[1:]
        return (torch.randn(n, *shape, generator=g),)

    def sizes(self) -> RowSizes:
        return self.network.sizes()

    def __call__(self, frames: Sequence[np.ndarray]) -> torch.Tensor:
        """Frames (an (N, H, W, 3) array or a list of (H, W, 3) arrays) -> latents (N, C, h, w).
        (Preprocessing is per pixel, the same bits at any thread count.)"""
        if len(frames) == 0:
            return torch.empty(0, *self.vision.latent_shape)
        return self.network(self.vision.preprocess(frames))


def encode_frames(vision: FrameSource, frames: Sequence[np.ndarray]) -> torch.Tensor:
    """Latents of `frames` through `vision`'s FrameEncoder (see FrameEncoder)."""
    return FrameEncoder.of(vision)(frames)
