"""Noise-correlation inflation of the static windows (``calibfit.windows.static``).

Tolerances
----------
The batch means are detrended: taken about their least-squares line in the
batch index, with ``m − 2`` degrees of freedom at ``m`` batches (``m/2 − 2``
for the ``m/2`` pair means).

White noise: each window axis's batch-means ratio at ``m`` batches is
``χ²(m−2)/(m−2)`` (the per-sample variance is known to ``n`` samples, far
better), so the pooled mean of ``K`` of them is ``χ²(K(m−2))/(K(m−2))`` and
the probability that it exceeds the detection limit ``1 + 3·√(2/(m−2)/K)`` is
an exact χ² tail; the false-alarm count over independent recordings is then
binomial, checked at a 10⁻³ two-sided false-failure rate. The variance of the
Richardson combination ``2·R(2b) − R(b)`` is ``2·tr(M²)`` for the quadratic
form ``M`` it is of a standard normal vector, computed here from the projectors.

A linear trend inside a window makes the batch means exactly linear in the
batch index, so the detrended sums of squares do not see it (to rounding);
the ratio's denominator, the per-sample variance, is taken raw (it cancels
against the window's ``sample_cov``, which the factor multiplies), so a trend
can only lower a ratio and the white-noise false-alarm bound still holds.

AR(1) noise ``x_t = φ·x_{t−1} + e_t``: with ``T`` the samples' correlation
matrix (``φ^|s−t|``), ``A`` the batch-averaging matrix and ``Q`` the projector
off a line in the batch index, the detrended batch sum of squares has the exact
expectation ``tr(Q·A·T·Aᵀ)·γ₀`` and the sample variance
``(tr T − 1ᵀT1/n)/(n − 1)·γ₀``; so the estimator's expectation (to O(1/n), the
ratio of expectations) and its residual bias against the true factor
``1ᵀT1/n/(E s²/γ₀)`` (≈ (1+φ)/(1−φ)) follow exactly. Its spread is
bounded by the white-noise variance of the Richardson combination
(:func:`calibfit.windows.inflation.richardson_var`) over ``K`` window axes; the
check is ``|estimate − E| ≤ 4·sd`` (false failure 6e-5 per φ), and the
residual bias itself must stay below 4 % of the true factor.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from calibfit.core.recording import Recording
from calibfit.windows.inflation import batch_ratio, richardson_var
from calibfit.windows.static import WindowOptions, window_stats

RATE = 200.0


def _recording(x: np.ndarray) -> Recording:
    n = x.shape[0]
    return Recording(name="r", sensor_id="s", sample_rate_hz=RATE, raw_units="counts",
                     time=np.arange(n) / RATE, raw=x)  # fmt: skip


def _windows(x: np.ndarray, n_w: int, n: int):
    rec = _recording(x)
    return window_stats(rec, [(i, i * n, (i + 1) * n) for i in range(n_w)], WindowOptions())


def _ar1(rng: np.random.Generator, phi: float, n_w: int, n: int) -> np.ndarray:
    """Independent stationary AR(1) windows (unit innovations), concatenated."""
    e = rng.standard_normal((n_w, n, 3))
    x = np.empty_like(e)
    x[:, 0] = e[:, 0] / np.sqrt(1 - phi**2)
    for t in range(1, n):
        x[:, t] = phi * x[:, t - 1] + e[:, t]
    return x.reshape(n_w * n, 3)


def _off_line(k: int) -> np.ndarray:
    """Projector off the least-squares line in the index, (k, k)."""
    X = np.vander(np.arange(k, dtype=float), 2, increasing=True)
    return np.eye(k) - X @ np.linalg.pinv(X)


def _averaging(n: int, b: int, m: int) -> np.ndarray:
    """(m, n): means of m consecutive batches of b of n samples."""
    A = np.zeros((m, n))
    for i in range(m):
        A[i, i * b : (i + 1) * b] = 1.0 / b
    return A


def _expected_ratios(T: np.ndarray, m: int) -> tuple[float, float, float]:
    """(E R(b), E R(2b), true factor n·var(mean)/E[s²]) for samples of correlation T."""
    n = T.shape[0]
    b, h = n // m, m // 2
    s2 = (np.trace(T) - T.sum() / n) / (n - 1)
    a1, a2 = _averaging(n, b, m), _averaging(n, 2 * b, h)
    r1 = b * np.trace(_off_line(m) @ a1 @ T @ a1.T) / (m - 2) / s2
    r2 = 2 * b * np.trace(_off_line(h) @ a2 @ T @ a2.T) / (h - 2) / s2
    return r1, r2, T.sum() / n / s2


def _expected_factor(phi: float, n: int, m: int) -> tuple[float, float, float]:
    """(expectation of the Richardson estimate, true factor, plain E R(b)) for an AR(1)."""
    k = np.arange(n)
    r1, r2, true = _expected_ratios(phi ** np.abs(k[:, None] - k[None, :]), m)
    return 2 * r2 - r1, true, r1


def test_white_noise_ratios_have_expectation_one_and_the_stated_spread() -> None:
    """Exact: the quadratic forms' traces and 2·tr(M²) under white noise."""
    m = WindowOptions().n_batches
    h = m // 2
    q1, q2 = _off_line(m), _off_line(h)
    pair = _averaging(m, 2, h) * np.sqrt(2)  # orthonormal rows: z ↦ pair means·√2
    m1 = q1 / (m - 2)
    m2 = pair.T @ q2 @ pair / (h - 2)
    assert np.trace(m1) == pytest.approx(1, abs=1e-12)
    assert np.trace(m2) == pytest.approx(1, abs=1e-12)
    rich = 2 * m2 - m1
    assert 2 * np.trace(rich @ rich) == pytest.approx(richardson_var(m), rel=1e-12)
    # and on data: a batch ratio is the quadratic form of the batch means
    rng = np.random.default_rng(11)
    x = rng.standard_normal((m * 40, 3))
    z = x.reshape(m, 40, 3).mean(axis=1) * np.sqrt(40) / np.sqrt(x.var(axis=0, ddof=1))
    r = batch_ratio(x, m)
    np.testing.assert_allclose(r[0], np.einsum("ia,ij,ja->a", z, m1, z), rtol=1e-12)
    np.testing.assert_allclose(r[1], np.einsum("ia,ij,ja->a", z, m2, z), rtol=1e-12)


def test_white_noise_false_alarm_rate_and_no_bias() -> None:
    rng = np.random.default_rng(3)
    m = WindowOptions().n_batches
    n_w, n, n_rec = 6, 600, 400
    K = 3 * n_w
    p_alarm = stats.chi2.sf((1 + 3 * np.sqrt(2 / (m - 2) / K)) * K * (m - 2), K * (m - 2))
    alarms = 0
    for _ in range(n_rec):
        ws = _windows(rng.standard_normal((n_w * n, 3)) * 3.0, n_w, n)
        alarms += any(w.inflation != 1.0 for w in ws)
    hi = stats.binom.isf(5e-4, n_rec, p_alarm)
    assert alarms <= hi, (alarms, hi, p_alarm)
    assert p_alarm < 3e-3  # the limit keeps the false-alarm rate of the old estimator


@pytest.mark.parametrize("phi", [0.3, 0.6, 0.9])
def test_ar1_factor_against_the_true_one(phi: float) -> None:
    rng = np.random.default_rng(int(phi * 10))
    n_w, n = 26, 600
    m = WindowOptions().n_batches
    ws = _windows(_ar1(rng, phi, n_w, n), n_w, n)
    est = ws[0].inflation
    assert all(w.inflation == est for w in ws)  # pooled: one factor for clean windows
    expected, true, old = _expected_factor(phi, n, m)
    assert abs(expected - true) / true < 0.04, (expected, true)  # residual bias, derived
    assert abs(true - (1 + phi) / (1 - phi)) / true < 0.03  # finite-n factor ≈ asymptotic
    sd = expected * np.sqrt(richardson_var(m) / (3 * n_w))
    assert abs(est - expected) <= 4 * sd, (est, expected, sd, true)
    # plain batch means (the estimator before the Richardson step) are biased 25 % low at 0.9
    if phi == 0.9:
        assert (true - old) / true > 0.2


def test_one_wandering_window_does_not_inflate_the_others() -> None:
    """A window whose offset wanders (a random walk: correlated, not a line) keeps its own factor.

    The rest stay 1. (Until the batch means were detrended this test planted a
    linear slide; a line is now, rightly, not noise: see the next test.) The
    walk's step gives an expected own ratio far above the outlier limit
    (computed exactly here), so the window is left out of the pool, and its
    factor is at least its own R(b).
    """
    rng = np.random.default_rng(5)
    n_w, n, sd, step = 20, 600, 3.0, 0.6
    m = WindowOptions().n_batches
    x = rng.standard_normal((n_w * n, 3)) * sd
    x[7 * n : 8 * n] += np.cumsum(rng.standard_normal((n, 3)) * step, axis=0)
    k = np.arange(1, n + 1)
    walk = np.minimum(k[:, None], k[None, :]) * step**2 / sd**2  # in units of the white var
    r1, _, _ = _expected_ratios(np.eye(n) + walk, m)
    dof = 3 * (m - 2)
    limit = stats.chi2.isf(1e-3 / n_w, dof) / dof  # pooled ratio ≈ 1
    assert r1 > 5 * limit, (r1, limit)  # the planted walk is clearly detectable
    ws = _windows(x, n_w, n)
    own = float(np.mean(batch_ratio(x[7 * n : 8 * n], m)[0]))
    assert own > limit
    assert ws[7].inflation >= own
    assert all(w.inflation == 1.0 for i, w in enumerate(ws) if i != 7)


def test_linear_trend_inside_windows_is_not_noise() -> None:
    """A steady drift in every window (a thermal ramp) leaves the factor at 1.

    Each window gets its own line, 0–2 σ across it (the old, non-detrended
    estimator read 0.34 σ as a factor ≈ 1.4). The detrended ratio is the
    trend-free one scaled by var(white)/var(with trend) ≤ 1, to rounding; so
    the false alarms stay within the white-noise binomial allowance.
    """
    rng = np.random.default_rng(8)
    m = WindowOptions().n_batches
    n_w, n, n_rec, sd = 6, 600, 200, 3.0
    K = 3 * n_w
    p_alarm = stats.chi2.sf((1 + 3 * np.sqrt(2 / (m - 2) / K)) * K * (m - 2), K * (m - 2))
    ramp = np.linspace(-0.5, 0.5, n)
    alarms = 0
    for r in range(n_rec):
        white = rng.standard_normal((n_w, n, 3)) * sd
        x = white + ramp[None, :, None] * rng.uniform(0, 2 * sd, (n_w, 1, 3))
        if r == 0:
            for w in range(n_w):
                a, c = batch_ratio(x[w], m), batch_ratio(white[w], m)
                scale = white[w].var(axis=0, ddof=1) / x[w].var(axis=0, ddof=1)
                np.testing.assert_allclose(a, c * scale, rtol=1e-9)
        ws = _windows(x.reshape(n_w * n, 3), n_w, n)
        alarms += any(w.inflation != 1.0 for w in ws)
    assert alarms <= stats.binom.isf(5e-4, n_rec, p_alarm), (alarms, p_alarm)
