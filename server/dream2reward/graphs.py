"""TorchScript traces of the networks, one per input shape: same numbers, no GIL between ops."""

from __future__ import annotations

import logging
import threading
import warnings
from collections.abc import Callable

import torch

log = logging.getLogger(__name__)


class ShapeGraphs:
    """A pure tensor function run as TorchScript traces, one per input shape, built on first use.

    Why: the networks are many small ops, and between eager ops Python takes the GIL, so two
    model lanes (and the server's gRPC threads) stall each other; a traced call runs the
    whole network without it (EfficientNet pair: 17 -> 12 ms alone, 22 -> 13 ms beside the
    field lane on the reference machine). A trace records the same aten kernels as eager,
    and calls only come at the few verified sizes (dream2reward.numerics), each traced once
    (RewardEngine.warm_up does it before serving); tests check traced == eager bitwise.
    `torch.jit.trace` is deprecated in torch 2.13: if it is unavailable or fails, the
    function runs eagerly (same numbers, slower), and `enabled=False` forces that.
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
