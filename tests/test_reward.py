"""The readout against the paper's equations and its propositions (hypothesis)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from dream2reward.model.reward import (
    Readout,
    RewardParams,
    alignment_reward,
    ema_smooth,
    normalize,
    with_progress,
)

P = RewardParams()
EXACT = RewardParams(eps_num=0.0)  # the propositions omit ε_num


def r(u, v, p=P, readout=Readout.FULL):
    t = alignment_reward(
        torch.as_tensor(u, dtype=torch.float64)[None],
        torch.as_tensor(v, dtype=torch.float64)[None],
        p,
        readout,
    )
    return {k: float(getattr(t, k)[0]) for k in ("raw", "angular", "magnitude", "log_ratio")}


def core(u, v):
    """s_t = a_t · r_mag (Eq. per_cand) without ε_num."""
    t = r(u, v, EXACT)
    return t["angular"] * t["magnitude"]


def test_exact_match_is_one():
    v = np.array([3.0, -1.0, 2.0])
    out = r(v, v)
    assert out["raw"] == pytest.approx(1.0, abs=1e-6)
    assert out["magnitude"] == 1.0 and out["log_ratio"] == 0.0


def test_opposite_direction_is_minus_one():
    v = np.array([3.0, -1.0, 2.0])
    assert r(-v, v)["raw"] == pytest.approx(-1.0, abs=1e-6)
    assert r(-v, v)["angular"] == pytest.approx(-1.0, abs=1e-6)


def test_zero_candidate_motion_is_penalised_not_zero():
    v = np.array([1.0, 2.0, 2.0])  # ‖v‖ = 3
    out = r(np.zeros(3), v)
    assert out["angular"] == 0.0
    assert out["log_ratio"] == pytest.approx(math.log((3 + 1e-6) / 1e-6))
    assert out["magnitude"] == pytest.approx(1e-6 / (3 + 1e-6))
    assert out["raw"] == pytest.approx(-0.3 * (1 - out["magnitude"]))  # ≈ -λ_pen


def test_zero_predicted_motion():
    u = np.array([0.0, 4.0, 3.0])
    out = r(u, np.zeros(3))
    assert out["angular"] == 0.0
    assert out["log_ratio"] == pytest.approx(math.log(1e-6 / (5 + 1e-6)))
    assert out["raw"] == pytest.approx(-0.3, abs=1e-6)


def test_both_static_is_neutral():
    out = r(np.zeros(3), np.zeros(3))
    assert out == {"raw": 0.0, "angular": 0.0, "magnitude": 1.0, "log_ratio": 0.0}


def test_formula_by_hand():
    u, v = np.array([1.0, 0.0]), np.array([1.0, 1.0])
    a = 1 / (1 * math.sqrt(2) + 1e-6)
    log_rho = math.log(math.sqrt(2) + 1e-6) - math.log(1 + 1e-6)
    m = math.exp(-abs(log_rho))
    out = r(u, v)
    assert out["angular"] == pytest.approx(a, rel=1e-12)
    assert out["magnitude"] == pytest.approx(m, rel=1e-12)
    assert out["raw"] == pytest.approx(a * m - 0.3 * (1 - m), rel=1e-12)


def test_clip_bounds_and_variants():
    g = torch.Generator().manual_seed(0)
    u = (
        torch.randn(2000, 16, generator=g, dtype=torch.float64)
        * torch.rand(2000, 1, generator=g, dtype=torch.float64)
        * 10
    )
    v = torch.randn(2000, 16, generator=g, dtype=torch.float64)
    t = alignment_reward(u, v)
    assert t.raw.min() >= -1 and t.raw.max() <= 1
    assert torch.equal(alignment_reward(u, v, readout=Readout.ANGLE).raw, t.angular)
    assert torch.equal(alignment_reward(u, v, readout=Readout.MAGNITUDE).raw, t.magnitude)
    # the clip is reached only through ε_num: raw ≥ -0.7 r_mag - 0.3 ≥ -1 analytically
    assert torch.all(t.raw >= -0.7 * t.magnitude - 0.3 - 1e-12)


REST = RewardParams(eps_num=4.0, eps_rest=4.0)  # the shipped setting: both at the motion floor


def test_rest_coordinate_by_hand_and_its_limits():
    """a_t = (<u,v> + ε_r²) / sqrt((‖u‖² + ε_r²)(‖v‖² + ε_r²)): the cosine of (u, ε_r), (v, ε_r)."""
    u, v = np.array([3.0, 0.0]), np.array([3.0, 3.0])
    a = (9 + 16) / math.sqrt((9 + 16) * (18 + 16))
    assert r(u, v, REST)["angular"] == pytest.approx(a, rel=1e-12)
    # both at rest (the field predicts a held state, the arm holds): they agree
    assert r(np.zeros(3), np.zeros(3), REST)["raw"] == 1.0
    assert r([0.1, -0.2, 0.0], [-0.1, 0.1, 0.2], REST)["angular"] > 0.99
    # an arm that froze while the field predicts motion: a ≈ ε_r / ‖v‖, and the penalty stays
    frozen = r(np.zeros(3), [300.0, 0.0, 0.0], REST)
    assert frozen["angular"] == pytest.approx(4 / math.sqrt(300**2 + 16), rel=1e-12)
    assert frozen["raw"] < -0.25
    # large motion: the paper's cosine, and the same sign
    big_u, big_v = np.array([300.0, 10.0, -50.0]), np.array([-200.0, 40.0, 90.0])
    plain = r(big_u, big_v, RewardParams(eps_num=4.0))["angular"]
    assert r(big_u, big_v, REST)["angular"] == pytest.approx(plain, abs=1e-3)
    assert r(-big_v, big_v, REST)["angular"] < -0.999


def test_rest_coordinate_off_is_the_paper_bitwise():
    g = torch.Generator().manual_seed(1)
    u, v = torch.randn(64, 8, generator=g, dtype=torch.float64), torch.randn(64, 8, generator=g)
    a, b = alignment_reward(u, v, P), alignment_reward(u, v, RewardParams(eps_rest=0.0))
    assert torch.equal(a.raw, b.raw) and torch.equal(a.angular, b.angular)


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4),
    st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4),
    st.floats(1e-3, 1e2),
)
def test_rest_coordinate_keeps_prop1(u, v, rest):
    """Cauchy–Schwarz on the augmented vectors: a_t ∈ [-1, 1], raw ≤ 1, raw = 1 iff u = v."""
    p = RewardParams(eps_num=rest, eps_rest=rest)
    t = r(u, v, p)
    assert -1 - 1e-12 <= t["angular"] <= 1 + 1e-12 and t["raw"] <= 1 + 1e-12
    if np.allclose(u, v, rtol=0, atol=0):
        assert t["raw"] == pytest.approx(1.0, abs=1e-9)
    if t["raw"] > 1 - 1e-9:  # the "only if": a reward of 1 means the same displacement
        scale = max(rest, float(np.linalg.norm(v)), 1.0)  # up to float resolution at that norm
        assert np.allclose(u, v, rtol=1e-3, atol=1e-3 * scale)


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-1e3, 1e3), min_size=4, max_size=4), st.floats(1e-3, 1e2))
def test_rest_coordinate_equality_at_the_same_vector(u, rest):
    """The "if" of Prop. 1 with the rest coordinate: u = v scores exactly 1, at any norm."""
    assert r(u, u, RewardParams(eps_num=rest, eps_rest=rest))["raw"] == pytest.approx(1, abs=1e-12)


def test_reward_constants_out_of_range_are_refused():
    for bad in ({"eps_rest": -1.0}, {"eps_num": -1e-6}, {"tau_m": 0.0}):
        with pytest.raises(ValueError, match="out of range"):
            RewardParams(**bad)


def test_symmetric_log_ratio():
    v = np.array([1.0, 2.0])
    assert r(2 * v, v, EXACT)["magnitude"] == pytest.approx(r(0.5 * v, v, EXACT)["magnitude"])


def test_normalize_and_display_smoothing():
    assert np.allclose(normalize([1.0, 3.0], 1.0, 2.0), [0.0, 1.0])
    y = ema_smooth(np.array([np.nan, 1.0, 0.0, np.nan, 1.0]))
    assert np.isnan(y[0]) and np.isnan(y[3])
    assert y[1] == 1.0 and y[2] == pytest.approx(0.35) and y[4] == pytest.approx(0.35**2 + 0.65)


def test_progress_term_by_hand():
    """r^raw_t + w·p_t: weight 0 is the paper's reward bitwise; a finished step (p = 1) earns w."""
    raw, p = np.array([-0.3, 0.2, 1.0]), np.array([0.0, 0.5, 1.0])
    assert np.array_equal(with_progress(raw, p, 0.0), raw)
    assert np.allclose(with_progress(raw, p, 0.5), [-0.3, 0.45, 1.5])


vectors = st.lists(st.floats(-10, 10, allow_nan=False), min_size=4, max_size=4).map(np.array)


def _nonzero(x):
    return np.linalg.norm(x) > 1e-3


@settings(max_examples=300, deadline=None)
@given(vectors, vectors)
def test_prop1_reward_at_most_one_with_equality_iff_same_vector(u, v):
    assume(_nonzero(u) and _nonzero(v))
    s = core(u, v)
    assert s <= 1 + 1e-12
    if s > 1 - 1e-9:  # up to float resolution at the vectors' norm
        assert np.allclose(u, v, rtol=1e-3, atol=1e-3 * max(float(np.linalg.norm(v)), 1.0))


@settings(max_examples=200, deadline=None)
@given(vectors, st.floats(0.01, 100))
def test_prop1_equality_on_positive_colinear_equal_norm(v, c):
    assume(_nonzero(v))
    assert core(c * v, v) == pytest.approx(math.exp(-abs(math.log(c))), rel=1e-9)
    assert core(v, v) == pytest.approx(1.0, abs=1e-12)


def _rotate(v, w, alpha):
    """A vector at angle alpha from v, in the plane of v and w."""
    e1 = v / np.linalg.norm(v)
    w = w - (w @ e1) * e1
    assume(np.linalg.norm(w) > 1e-3)
    e2 = w / np.linalg.norm(w)
    return math.cos(alpha) * e1 + math.sin(alpha) * e2


@settings(max_examples=300, deadline=None)
@given(vectors, vectors, st.floats(0.0, math.pi), st.floats(-3, 3), st.floats(0, 0.5))
def test_prop1_angular_and_magnitude_caps(v, w, alpha, log_scale, extra):
    assume(_nonzero(v))
    u = (
        _rotate(v, w, alpha + extra if alpha + extra <= math.pi else alpha)
        * np.linalg.norm(v)
        * math.exp(log_scale)
    )
    delta = abs(log_scale)
    s = core(u, v)
    tol = 1e-9
    if alpha <= math.pi / 2:
        assert s <= math.cos(alpha) + tol  # angular cap: deviation ≥ α
        assert s <= math.cos(alpha) * math.exp(-delta) + tol  # product bound
    else:
        assert s <= tol  # wrong direction: r ≤ 0
    assert s <= math.exp(-delta) + tol  # magnitude cap exp(-δ/τ_m), τ_m = 1


@settings(max_examples=300, deadline=None)
@given(vectors, vectors, vectors, st.floats(1e-4, 1.0))
def test_prop2_more_aligned_is_strictly_better_at_equal_magnitude(v, a, b, _):
    assume(_nonzero(v) and _nonzero(a) and _nonzero(b))
    # equal norms -> equal magnitude factors; then reward is strictly increasing in cos
    a = a / np.linalg.norm(a) * 2.0
    b = b / np.linalg.norm(b) * 2.0
    ca, cb = r(a, v, EXACT)["angular"], r(b, v, EXACT)["angular"]
    assume(abs(ca - cb) > 1e-9)
    assert (r(a, v)["raw"] > r(b, v)["raw"]) == (ca > cb)


@settings(max_examples=500, deadline=None)
@given(vectors, vectors, vectors, st.floats(1e-3, 2.0))
def test_corollary_post_processed_lipschitz_bound(u, v, d, eps):
    assume(_nonzero(u) and _nonzero(v) and _nonzero(d))
    v2 = v + d / np.linalg.norm(d) * eps  # ‖ṽ - v‖ = ε
    m = min(np.linalg.norm(v), np.linalg.norm(v2))
    assume(m > 1e-2)
    lam, tau = EXACT.lambda_pen, EXACT.tau_m
    L_post = 2 / m + (1 + lam) / (tau * m)
    diff = abs(r(u, v2, EXACT)["raw"] - r(u, v, EXACT)["raw"])
    assert diff <= L_post * eps + 1e-9
    L = 2 / m + 1 / (tau * m)  # Proposition 3 on the core score
    assert abs(core(u, v2) - core(u, v)) <= L * eps + 1e-9
