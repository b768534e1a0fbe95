"""The temporal grid: frames with timestamps onto the model's frame rate."""

from __future__ import annotations

import pytest

from dream2reward.foundations.errors import InputError
from dream2reward.model.grid import GridClock, gap_fill


def steps(ts, fps):
    clock = GridClock(fps)
    return [(p.step, p.gap) for p in (clock.place(t) for t in ts)]


def test_same_rate_puts_every_frame_on_the_grid():
    assert steps([0.0, 0.1, 0.2, 0.3], 10) == [(0, 0), (1, 0), (2, 0), (3, 0)]


def test_origin_is_the_first_timestamp():
    assert steps([5.0, 5.1, 5.2], 10) == [(0, 0), (1, 0), (2, 0)]


def test_faster_stream_drops_frames_off_the_grid():
    ts = [i / 30 for i in range(8)]  # 30 Hz onto 20 fps
    assert [s for s, _ in steps(ts, 20)] == [0, 1, None, 2, 3, None, 4, 5]


def test_slower_stream_fills_gaps():
    assert steps([0.0, 0.1, 0.2], 20) == [(0, 0), (2, 1), (4, 1)]


def test_non_increasing_and_nan_timestamps_are_errors():
    clock = GridClock(10)
    clock.place(0.0)
    with pytest.raises(InputError, match="increase"):
        clock.place(0.0)
    with pytest.raises(InputError, match="NaN"):
        clock.place(float("nan"))


def test_gap_fill_is_linear_in_time():
    assert gap_fill(2, 0.0, 5, 3.0) == [(3, 1.0), (4, 2.0)]
    assert gap_fill(2, 0.0, 3, 3.0) == []
