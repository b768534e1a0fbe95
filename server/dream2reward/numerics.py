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

from collections.abc import Callable

import torch

# Rows per network call. 2 keeps single-stream latency low (a lone frame costs two rows)
# while on CPUs larger batches buy little: measured per-frame cost of the encoder is lower
# in pairs than in batches of 32 on this project's 2-core reference machine.
CHUNK = 2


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
