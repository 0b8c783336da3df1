"""The sensor model: the seed's equations, forward/inverse identities, K ⇄ (M, S), cubics.

Tolerances of the property tests come from float64 rounding: every step of
``forward`` and ``inverse`` is a sum, a division or a 3×3 product/solve,
each with a relative error of a few ε = 2.2e-16 on the magnitudes it
combines; the 3×3 solve amplifies by the condition number of ``M``. The
bounds below are those magnitudes times ε times a constant of 32 (a few
operations per step, each at most ½ ulp, summed with margin).

Two details keep the bounds valid for tiny values (hypothesis finds them):
vector magnitudes are bounded by ``√3 · max|x|`` instead of
``numpy.linalg.norm``, whose squares underflow to 0 below 1e-154; and a
product or quotient that underflows carries an absolute error of up to half
the smallest subnormal (IEEE 754 gradual underflow) on top of its relative
error, so each bound has the absolute floor ``K_ROUND · η · cond(M) ·
max(1, 1/|S|)`` with η = ``finfo(float).smallest_subnormal``.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from calibfit.core import model

EPS = np.finfo(float).eps
ETA = np.finfo(float).smallest_subnormal
K_ROUND = 32.0
DT_MAX = 95.0  # |T − 25| for T in −60 … 120 °C

finite = {"allow_nan": False, "allow_infinity": False, "allow_subnormal": False}
TINY = 1e-290  # below this, products underflow to subnormals and lose relative precision


@st.composite
def thermal_terms(draw: st.DrawFn) -> np.ndarray:
    """Wide random (12, 4) terms whose values stay in range over −60 … 120 °C.

    Scales of either sign with |S| in 1e-3 … 1e4, misalignment within ±0.2,
    biases within ±1e6; each temperature part moves a coefficient by at most
    45 % of its constant (scales) or by at most the stated range.
    """
    terms = np.zeros((12, 4))
    powers = DT_MAX ** np.arange(1, 4)
    frac = lambda n: np.array(draw(st.lists(st.floats(-1, 1, **finite), min_size=n,  # noqa: E731
                                              max_size=n)))
    m0 = frac(6) * 0.1
    terms[0:6, 0] = m0
    terms[0:6, 1:] = frac(18).reshape(6, 3) * 0.1 / 3 / powers
    exps = np.array(draw(st.lists(st.floats(-3, 4, **finite), min_size=3, max_size=3)))
    signs = np.array(draw(st.lists(st.sampled_from([-1.0, 1.0]), min_size=3, max_size=3)))
    s0 = signs * 10.0**exps
    terms[6:9, 0] = s0
    terms[6:9, 1:] = frac(9).reshape(3, 3) * 0.15 / powers * np.abs(s0)[:, None]
    terms[9:12, 0] = frac(3) * 1e6
    terms[9:12, 1:] = frac(9).reshape(3, 3) * 1e4 / powers
    return terms


b_d_strategy = st.one_of(
    st.floats(-(2.0**24), 2.0**24, **finite),
    hnp.arrays(np.float64, 3, elements=st.floats(-(2.0**24), 2.0**24, **finite)),
)


def _temperatures(n: int) -> st.SearchStrategy:
    return st.one_of(
        st.none(),
        st.floats(-60, 120, **finite),
        hnp.arrays(np.float64, n, elements=st.floats(-60, 120, **finite)),
    )


@st.composite
def model_case(draw: st.DrawFn) -> tuple:
    n = draw(st.integers(1, 8))
    terms = draw(thermal_terms())
    b_d = draw(b_d_strategy)
    temp = draw(_temperatures(n))
    return n, terms, b_d, temp


def _norm_bound(x: np.ndarray) -> np.ndarray:
    """√3 · max|x| per row: an upper bound of the 2-norm of 3-vectors that cannot underflow."""
    return np.sqrt(3.0) * np.max(np.abs(x), axis=-1)


def _underflow_floor(S: np.ndarray, cond: np.ndarray) -> np.ndarray:
    """Absolute error budget of underflowing products and quotients, per row."""
    return K_ROUND * ETA * cond[:, None] * np.maximum(1.0, 1.0 / np.abs(S))


def _bound_parts(terms, temp, b_d, n):
    vals = model.coefficients_at(terms, temp)
    vals = np.broadcast_to(vals, (n, 12))
    M, S, B = model.unpack(vals)
    cond = np.linalg.cond(M)
    return M, S, B, cond, np.abs(np.broadcast_to(b_d, 3))


@settings(max_examples=150, deadline=None)
@given(model_case(), st.data())
def test_inverse_of_forward_is_identity(case: tuple, data: st.DataObject) -> None:
    n, terms, b_d, temp = case
    V = data.draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-(2.0**25), 2.0**25,
                                                                       **finite)))
    A = model.forward(V, terms, temp, b_d)
    V2 = model.inverse(A, terms, temp, b_d)
    _, S, B, cond, bd = _bound_parts(terms, temp, b_d, n)
    u = (bd + np.abs(B) + np.abs(V)) / np.abs(S)  # |(B_D + B − V)/S| bound before cancellation
    tol = K_ROUND * EPS * (bd + np.abs(B) + np.abs(V)
                           + np.abs(S) * cond[:, None] * _norm_bound(u)[:, None])
    tol = tol + _underflow_floor(S, cond)
    assert np.all(np.abs(V2 - V) <= tol)


@settings(max_examples=150, deadline=None)
@given(model_case(), st.data())
def test_forward_of_inverse_is_identity(case: tuple, data: st.DataObject) -> None:
    n, terms, b_d, temp = case
    A = data.draw(hnp.arrays(np.float64, (n, 3), elements=st.floats(-400, 400, **finite)))
    V = model.inverse(A, terms, temp, b_d)
    A2 = model.forward(V, terms, temp, b_d)
    _, S, B, cond, bd = _bound_parts(terms, temp, b_d, n)
    # V carries absolute rounding of its magnitudes; forward divides by S and mixes by M
    mag = bd + np.abs(B) + np.abs(V) + np.abs(S) * cond[:, None] * _norm_bound(A)[:, None]
    tol = K_ROUND * EPS * cond[:, None] * np.max(mag / np.abs(S), axis=1)[:, None] * 3
    tol = tol + _underflow_floor(S, cond)
    assert np.all(np.abs(A2 - A) <= tol)


# ----------------------------------------------------------------- the seed's equations
# B_D = 100, B = (2, −4, 6), V = (52, 196, −94)  →  B_D + B − V = (50, −100, 200)
# S = (−5, 10, 20)  →  (B_D + B − V)/S = (−10, −10, 10)
# M_XY = 0.01, M_XZ = −0.02, M_YX = 0.03, M_YZ = 0.04, M_ZX = −0.05, M_ZY = 0.06
# A_X = −10 + 0.01·(−10) + (−0.02)·10   = −10.3
# A_Y = 0.03·(−10) + (−10) + 0.04·10     = −9.9
# A_Z = (−0.05)·(−10) + 0.06·(−10) + 10 = 9.9
HAND_VALUES = np.array([0.01, -0.02, 0.03, 0.04, -0.05, 0.06, -5.0, 10.0, 20.0, 2.0, -4.0, 6.0])
HAND_V = np.array([52.0, 196.0, -94.0])
HAND_A = np.array([-10.3, -9.9, 9.9])


def _constant_terms(values: np.ndarray) -> np.ndarray:
    terms = np.zeros((12, 4))
    terms[:, 0] = values
    return terms


def _seed_equations(values: np.ndarray, V: np.ndarray, b_d: float) -> np.ndarray:
    """The three algebraic equations of the seed page, written out term by term."""
    M_XY, M_XZ, M_YX, M_YZ, M_ZX, M_ZY, S_X, S_Y, S_Z, B_X, B_Y, B_Z = values
    V_X, V_Y, V_Z = V
    B_D = b_d
    A_X = (B_D + B_X - V_X) / S_X + M_XY * (B_D + B_Y - V_Y) / S_Y + M_XZ * (B_D + B_Z - V_Z) / S_Z
    A_Y = M_YX * (B_D + B_X - V_X) / S_X + (B_D + B_Y - V_Y) / S_Y + M_YZ * (B_D + B_Z - V_Z) / S_Z
    A_Z = M_ZX * (B_D + B_X - V_X) / S_X + M_ZY * (B_D + B_Y - V_Y) / S_Y + (B_D + B_Z - V_Z) / S_Z
    return np.array([A_X, A_Y, A_Z])


def test_matrix_form_matches_hand_computed_values() -> None:
    terms = _constant_terms(HAND_VALUES)
    np.testing.assert_allclose(model.forward(HAND_V, terms, None, 100.0), HAND_A, rtol=1e-14)
    np.testing.assert_allclose(_seed_equations(HAND_VALUES, HAND_V, 100.0), HAND_A, rtol=1e-14)
    np.testing.assert_allclose(model.forward(HAND_V, terms, 25.0, [100.0] * 3), HAND_A,
                               rtol=1e-14)
    np.testing.assert_allclose(model.inverse(HAND_A, terms, None, 100.0), HAND_V, rtol=1e-14)


def test_thermal_hand_value() -> None:
    # S_X(T = 35 °C), ΔT = 10: −5 + 0.1·10 + 0.001·100 − 0.0001·1000 = −4.0
    # (B_D + B − V)/S = (50/(−4), −10, 10) = (−12.5, −10, 10)
    # A_X = −12.5 + 0.01·(−10) + (−0.02)·10       = −12.8
    # A_Y = 0.03·(−12.5) + (−10) + 0.04·10         = −9.975
    # A_Z = (−0.05)·(−12.5) + 0.06·(−10) + 10      = 10.025
    terms = _constant_terms(HAND_VALUES)
    terms[6] = [-5.0, 0.1, 0.001, -0.0001]
    a = model.forward(HAND_V, terms, 35.0, 100.0)
    np.testing.assert_allclose(a, [-12.8, -9.975, 10.025], rtol=1e-14)
    assert model.coefficients_at(terms, 35.0)[6] == pytest.approx(-4.0, rel=1e-15)


@settings(max_examples=100, deadline=None)
@given(thermal_terms(), b_d_strategy, st.floats(-60, 120, **finite),
       hnp.arrays(np.float64, 3, elements=st.floats(-(2.0**24), 2.0**24, **finite)))
def test_matrix_form_matches_seed_equations(terms, b_d, temp, V) -> None:
    values = model.coefficients_at(terms, temp)
    bd = np.broadcast_to(b_d, 3)
    abd = np.abs(bd)
    A = model.forward(V, terms, temp, b_d)
    M, S, B = model.unpack(values)
    # the seed writes a scalar B_D; per axis, B_D of axis j enters column j
    d = (bd + B - V) / S
    expect = np.array([
        d[0] + values[0] * d[1] + values[1] * d[2],
        values[2] * d[0] + d[1] + values[3] * d[2],
        values[4] * d[0] + values[5] * d[1] + d[2],
    ])
    tol = K_ROUND * EPS * (np.abs(M) @ ((abd + np.abs(B) + np.abs(V)) / np.abs(S)))
    assert np.all(np.abs(A - expect) <= tol)
    if np.ptp(bd) == 0:  # a scalar B_D: the seed's equations verbatim
        seed = _seed_equations(values, V, float(bd[0]))
        assert np.all(np.abs(A - seed) <= tol)


def test_per_sample_temperature_equals_one_at_a_time() -> None:
    rng = np.random.default_rng(3)
    terms = _constant_terms(HAND_VALUES)
    terms[:, 1:] = rng.normal(0, 1e-5, (12, 3))
    V = rng.normal(0, 100, (5, 3))
    T = np.array([-40.0, 0.0, 25.0, 60.0, 85.0])
    A = model.forward(V, terms, T, 100.0)
    for k in range(5):
        np.testing.assert_array_equal(A[k], model.forward(V[k], terms, T[k], 100.0))


# ----------------------------------------------------------------- K ⇄ (M, S), pack/unpack
@settings(max_examples=100, deadline=None)
@given(thermal_terms())
def test_k_round_trip(terms: np.ndarray) -> None:
    M, S, _ = model.unpack(terms[:, 0])
    K = model.k_from_ms(M, S)
    M2, S2 = model.ms_from_k(K)
    np.testing.assert_array_equal(np.diagonal(M2), [1.0, 1.0, 1.0])
    np.testing.assert_allclose(S2, S, rtol=4 * EPS)
    np.testing.assert_allclose(M2, M, rtol=4 * EPS, atol=TINY)
    np.testing.assert_allclose(model.k_from_ms(M2, S2), K, rtol=8 * EPS)
    np.testing.assert_array_equal(model.pack(*model.unpack(terms[:, 0])), terms[:, 0])


def test_k_is_m_times_inverse_scale() -> None:
    M, S, _ = model.unpack(HAND_VALUES)
    np.testing.assert_allclose(model.k_from_ms(M, S), M @ np.diag(1 / S), rtol=1e-15)


# ----------------------------------------------------------------- cubics
@settings(max_examples=100, deadline=None)
@given(hnp.arrays(np.float64, 4, elements=st.floats(-1e6, 1e6, **finite)),
       hnp.arrays(np.float64, st.integers(1, 10), elements=st.floats(-60, 120, **finite)))
def test_eval_cubic_matches_numpy_polynomial(c: np.ndarray, T: np.ndarray) -> None:
    dT = T - 25.0
    want = np.polynomial.polynomial.polyval(dT, c)
    got = model.eval_cubic(c, T)
    scale = np.abs(c) @ np.abs(dT[None, :]) ** np.arange(4)[:, None]
    assert np.all(np.abs(got - want) <= K_ROUND * EPS * (scale + 1e-300))


def test_eval_cubic_reference_temperature_and_broadcast() -> None:
    terms = np.arange(48, dtype=float).reshape(12, 4)
    np.testing.assert_array_equal(model.eval_cubic(terms, 25.0), terms[:, 0])
    np.testing.assert_array_equal(model.coefficients_at(terms), terms[:, 0])
    assert model.coefficients_at(terms, np.zeros(7)).shape == (7, 12)
    with pytest.raises(ValueError, match="12, 4"):
        model.coefficients_at(terms[:, :3], 0.0)
