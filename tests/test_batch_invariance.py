"""Batch invariance machinery: call-size splitting, the probe of invariant sizes, and the
engine calling its networks only at those sizes."""

from __future__ import annotations

import numpy as np
import torch
from hypothesis import given
from hypothesis import strategies as st

from conftest import moving_square
from dream2reward.foundations.batch_invariance import (
    CHUNK,
    RowSizes,
    ShapeGraphs,
    bitwise_equal,
    fixed_chunks,
    probe_row_sizes,
    split_rows,
)


@given(n=st.integers(1, 200), lo=st.integers(1, 4), width=st.integers(0, 40))
def test_pieces_cover_every_row_within_the_verified_sizes(n, lo, width):
    sizes = RowSizes(lo, lo + width)
    pieces = sizes.pieces(n)
    assert all(sizes.lo <= p <= sizes.hi for p in pieces)
    assert sum(pieces) >= n and sum(pieces) - n < sizes.lo  # padding only below lo


def test_split_rows_pads_by_repeating_the_last_row_and_trims():
    calls = []

    def fn(x):
        calls.append(len(x))
        return x * 2

    x = torch.arange(7.0)[:, None]
    assert torch.equal(split_rows(fn, x, RowSizes(2, 3)), x * 2)
    assert calls == [3, 2, 2]
    calls.clear()
    assert torch.equal(fixed_chunks(fn, x[:1]), x[:1] * 2) and calls == [CHUNK]


def test_probe_finds_the_sizes_a_rowwise_function_allows():
    rows = torch.randn(17, 3)
    assert probe_row_sizes(lambda x: x.exp() * 3, (rows,), 16) == RowSizes(1, 16)


def test_probe_excludes_sizes_whose_rows_change():
    def lone_row_differs(x):  # like oneDNN's 3x3 convolution: another path for one row
        return x * 3 if len(x) > 1 else x * 3 + 1e-3

    def big_calls_differ(x):  # like a GEMM that re-blocks from 6 rows on
        return x * 3 + (1e-3 if len(x) >= 6 else 0.0)

    rows = torch.randn(17, 3) + 1
    assert probe_row_sizes(lone_row_differs, (rows,), 16) == RowSizes(2, 16)
    assert probe_row_sizes(big_calls_differ, (rows,), 16) == RowSizes(1, 5)


def test_probe_falls_back_to_fixed_chunks_when_every_size_differs():
    rows = torch.randn(9, 3) + 1
    assert probe_row_sizes(lambda x: x + 1e-3 * len(x), (rows,), 8) == RowSizes(CHUNK, CHUNK)


def test_probe_sees_rows_that_depend_on_their_position():
    rows = torch.randn(9, 3) + 1
    position = torch.arange(20.0)[:, None] * 1e-3
    # no usable range: the fallback (which cannot help such a function either)
    assert probe_row_sizes(lambda x: x + position[: len(x)], (rows,), 8) == RowSizes(CHUNK, CHUNK)


def test_the_engine_calls_its_networks_only_at_the_probed_sizes(tiny_model, monkeypatch):
    eng, cfg = tiny_model.engine, tiny_model.config
    field, encoder = eng.field_sizes(), eng.encoder_sizes()
    assert 1 <= field.lo < field.hi and 1 <= encoder.lo < encoder.hi
    calls: dict[str, list[int]] = {"field": [], "encoder": []}

    def recorder(name, graph):
        def call(*xs):
            calls[name].append(len(xs[0]))
            return graph(*xs)

        return call

    # each network's calls go through its `graph` (a trace per shape, or the eager method)
    monkeypatch.setattr(eng.trunk, "graph", recorder("field", eng.trunk.graph))
    monkeypatch.setattr(eng.frames.network, "graph", recorder("encoder", eng.frames.network.graph))
    n = field.hi + 3  # more than one call's worth
    hist = torch.zeros(n, cfg.history, *cfg.latent_shape)
    eng.predict(hist, eng.goal("push")[None].expand(n, -1))
    assert sorted(calls["field"]) == sorted(field.pieces(n) * cfg.ode_steps)
    eng.encode([np.zeros((64, 64, 3), np.uint8)] * (encoder.hi + 1))
    assert calls["encoder"] == encoder.pieces(encoder.hi + 1)


def test_one_encode_path(tiny_model):
    """Training's latent cache, the offline scorer and the server all encode through a
    FrameEncoder: the same latents, bit for bit, even from another instance of the encoder."""
    from dream2reward.encoders import build_visual
    from dream2reward.foundations.batch_invariance import FrameEncoder, encode_frames
    from dream2reward.training.latent_cache import grid_latents

    eng, fps = tiny_model.engine, tiny_model.config.fps
    assert FrameEncoder.of(eng.vision) is eng.frames  # the engine's is the encoder's
    frames = moving_square(11)
    z = grid_latents(eng.vision, frames, np.arange(11) / fps, fps, batch_size=4)
    assert torch.equal(eng.normalizer(z), eng.encode(list(frames)))
    fresh = build_visual(eng.vision.spec)  # as the trainer builds it
    assert torch.equal(encode_frames(fresh, frames), z)


class _ByRowCount(torch.nn.Module):
    """Rows doubled in calls of more than two rows: a branch a trace records only one side of."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * 2 if x.shape[0] > 2 else x + 0


class _Flattened(torch.nn.Module):
    """A row count written into the trace as a constant (a Python int from the shape)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x + 1).reshape(1, -1) if x.shape[0] == 1 else x + 1


class _Reshaped(torch.nn.Module):
    """A row count baked into a reshape: the trace refuses other counts."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x + 1).reshape(int(x.shape[0]), 6)


class _Clamped(torch.nn.Module):
    """A branch on the row count whose sides agree on N(0, 1) rows, not on the data: the real
    rows are checked too."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.clamp(-20, 20) if x.shape[0] > 2 else x * 1


def test_a_trace_is_reused_at_another_row_count_only_where_it_gives_eager_bits():
    """ShapeGraphs traces a network once and keeps that trace for other row counts where it
    gives eager's bits there (on random rows and on the call's own); a trace that takes a branch
    on the row count, or holds it as a constant, is traced again. Eager's bits either way, on
    every later call too."""
    linear = torch.nn.Linear(6, 3).requires_grad_(False)
    graphs = ShapeGraphs(linear, "forward")
    xs = [torch.randn(n, 6, generator=torch.Generator().manual_seed(n)) for n in (1, 2, 5, 8)]
    for _ in range(4):  # the JIT profiles the first calls and optimises later ones
        assert all(bitwise_equal(graphs(x), linear(x)) for x in xs)
    assert len(graphs.traced_shapes) == 4 and len({id(g) for g in graphs._graphs.values()}) == 1
    big = torch.randn(4, 6) * 100
    for module, x in ((_ByRowCount(), None), (_Flattened(), None), (_Reshaped(), None),
                      (_Clamped(), big)):  # fmt: skip
        graphs = ShapeGraphs(module, "forward")
        x = torch.randn(4, 6) if x is None else x
        for _ in range(3):
            for y in (torch.randn(1, 6), torch.randn(4, 2, 3), x):  # the 2nd: other trailing
                assert bitwise_equal(graphs(y), module(y)), type(module).__name__
        assert len({id(g) for g in graphs._graphs.values()}) == 3, type(module).__name__


def test_bitwise_equal_tells_signed_zeros_apart():
    z = torch.zeros(3)
    assert bitwise_equal(z, z.clone()) and not bitwise_equal(z, -z)
    assert bitwise_equal(torch.tensor([float("nan")]), torch.tensor([float("nan")]))
    assert not bitwise_equal(z, z.double()) and not bitwise_equal((z,), (z,))
