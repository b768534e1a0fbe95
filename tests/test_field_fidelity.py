"""research.field_fidelity: the teacher / student agreement figures of issue 43."""

from __future__ import annotations

import numpy as np
import pytest

from research.field_fidelity import TERMS, compare


def _report(path, ids, rewards):
    path.mkdir()
    arrays = {"success": np.ones(len(ids), bool), "episode/id": np.array(ids)}
    for term in TERMS:
        arrays |= {f"{term}/{i}": np.asarray(r, float) for i, r in enumerate(rewards)}
    np.savez(path / "streams.npz", **arrays)
    return path


def test_known_answers_and_other_episodes_are_refused(tmp_path):
    t = [[np.nan, 0.0, 1.0, 2.0], [np.nan, 1.0, 3.0]]
    s = [[np.nan, 0.5, 1.5, 2.5], [np.nan, 1.5, 3.5]]  # the teacher + 0.5 everywhere
    a = _report(tmp_path / "t", ["e0", "e1"], t)
    b = _report(tmp_path / "s", ["e0", "e1"], s)
    out = compare(a, b)["Dream2Reward"]
    assert out["frames"] == 5  # the unscored (NaN) frames are left out
    assert out["frame_r"] == pytest.approx(1.0)
    assert out["frame_mean_abs_diff"] == pytest.approx(0.5)
    assert out["episode_mean_abs_diff"] == pytest.approx(0.5)
    assert compare(a, a)["Dream2Reward"]["frame_p99_abs_diff"] == 0.0
    c = _report(tmp_path / "c", ["e0", "e9"], s)
    with pytest.raises(SystemExit, match="other episodes"):
        compare(a, c)
