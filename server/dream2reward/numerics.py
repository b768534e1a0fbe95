"""Batch invariance: why every network call runs on fixed-shape chunks.

CPU kernels (oneDNN convolutions, BLAS GEMMs, vectorised reductions) choose their algorithm
and summation order from the tensor shapes and the thread count. The same frame encoded in
a batch of 1, 3 or 17 can therefore differ in the last bits, and a reward would depend on
which other sessions it happened to share a micro-batch with.

Dream2Reward calls every network on chunks of exactly `CHUNK` rows (the last chunk padded by
repeating its final row). A row's result then depends only on its own input: offline scoring
of whole episodes and the streaming server, however it batches, produce bitwise-identical
rewards on the same machine, torch build and thread count (tests check this at 1 and 2
threads; the server reports its thread count in ModelInfo).
"""

from __future__ import annotations

import logging
import threading
import warnings
from collections.abc import Callable

import torch

log = logging.getLogger(__name__)

# Rows per network call. Encoder and readout: 2 keeps a lone frame cheap (it costs two rows;
# the encoder's per-frame cost barely falls beyond pairs on CPUs). Field: 4, because a row of
# 10 Euler steps costs ~8 ms in pairs but ~6 ms in fours on the 2-core reference machine; with
# predictive precompute a lone stream's field work is off its critical path anyway. Both
# values are part of the numerics (changing them changes rewards in the last bits).
CHUNK = 2
FIELD_CHUNK = 4


def fixed_chunks(
    fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor, chunk: int = CHUNK
) -> torch.Tensor:
    """fn applied to x (N, ...) in calls of exactly `chunk` rows; returns (N, ...)."""
    n = len(x)
    if n == 0:
        raise ValueError("fixed_chunks needs at least one row")
    pad = (-n) % chunk
    if pad:
        x = torch.cat([x, x[-1:].expand(pad, *x.shape[1:])])
    out = torch.cat([fn(x[i : i + chunk]) for i in range(0, len(x), chunk)])
    return out[:n]


class ShapeGraphs:
    """A pure tensor function run as TorchScript traces, one per input shape, built on first use.

    Why: the networks are many small ops, and between eager ops Python takes the GIL, so two
    model lanes (and the server's gRPC threads) stall each other; a traced call runs the
    whole network without it (EfficientNet chunk: 17 -> 12 ms alone, 22 -> 13 ms beside the
    field lane on the reference machine). A trace records the same aten kernels as eager,
    and the fixed-shape chunks above mean each shape is traced once; tests check traced ==
    eager bitwise. `torch.jit.trace` is deprecated in torch 2.13: if it is unavailable or
    fails, the function runs eagerly (same numbers, slower), and `enabled=False` forces that.
    """

    def __init__(self, module: torch.nn.Module, method: str, enabled: bool = True):
        self.module, self.method, self.enabled = module, method, enabled
        self.fn: Callable[..., torch.Tensor] = getattr(module, method)
        self._graphs: dict[tuple, Callable[..., torch.Tensor]] = {}
        self._lock = threading.Lock()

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
