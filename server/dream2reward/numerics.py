"""Batch invariance: which call sizes a network may be run at without changing any row.

CPU kernels (oneDNN convolutions, BLAS GEMMs, vectorised reductions) choose their algorithm
and summation order from the tensor shapes and the thread count. The same frame encoded in
a batch of 1, 3 or 17 can therefore differ in the last bits, and a reward would depend on
which other sessions it happened to share a micro-batch with.

Two ways to make a row's result depend only on its own input:

- fixed chunks: every call has exactly `chunk` rows (the last padded by repeating its final
  row). Invariant by construction; a lone row pays for `chunk` rows. The readout and encoder
  plug-ins too large to probe at load run this way, in pairs (`CHUNK`).
- verified sizes: `probe_row_sizes` runs a network at every size 1..max on a probe batch
  (two offsets) and finds the range [lo, hi] of sizes whose rows agree bitwise; calls are
  then split into pieces within that range (`split_rows`), padded only below `lo`. The field
  and the embedded encoder run this way: on the reference machine oneDNN's 3×3 convolution
  differs only for a lone row and its 1×1 GEMMs from 16 rows on, so field calls take 2..15
  rows (a lone stream integrates two rows instead of a fixed chunk of four), and
  EfficientNet calls any of 1..8 frames. The probe runs once per network and thread count
  on the machine itself (~1 s at load); if no range of two sizes exists, fixed chunks.

Either way offline scoring of whole episodes and the streaming server, however they batch,
produce bitwise-identical rewards on the same machine, torch build and thread count (tests
check this at 1 and 2 threads; the server reports its thread count in ModelInfo).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

# Runs fn on each part and returns the results in order: `split_rows`'s pluggable loop.
CallRunner = Callable[
    [Callable[[torch.Tensor], torch.Tensor], list[torch.Tensor]], list[torch.Tensor]
]

# Rows per fixed-chunk call (readout, unprobed encoders, the probe's fallback). Part of the
# numerics: changing it changes rewards in the last bits.
CHUNK = 2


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
    fn: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    sizes: RowSizes,
    run_calls: CallRunner | None = None,
) -> torch.Tensor:
    """fn applied to x (N, ...) in calls of `sizes.pieces(N)` rows; returns (N, ...).

    `run_calls(fn, parts)` -> [fn(p) for p in parts], in order, however it likes (the serving
    layer spreads the calls over two threads); the rows are the same whichever runs them."""
    n = len(x)
    if n == 0:
        raise ValueError("split_rows needs at least one row")
    parts, start = [], 0
    for size in sizes.pieces(n):
        part = x[start : start + size]
        if len(part) < size:  # pad by repeating the final row
            part = torch.cat([part, part[-1:].expand(size - len(part), *part.shape[1:])])
        parts.append(part)
        start += size
    out = run_calls(fn, parts) if run_calls is not None else [fn(p) for p in parts]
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
