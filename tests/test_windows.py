"""Noise-correlation inflation of the static windows (``calibfit.windows``).

Tolerances
----------
White noise: each window axis's batch-means ratio at ``m`` batches is
``χ²(m−1)/(m−1)`` (the per-sample variance is known to ``n`` samples, far
better), so the pooled mean of ``K`` of them is ``χ²(K(m−1))/(K(m−1))`` and
the probability that it exceeds the detection limit ``1 + 3·√(2/(m−1)/K)`` is
an exact χ² tail; the false-alarm count over independent recordings is then
binomial, checked at a 10⁻³ two-sided false-failure rate.

AR(1) noise ``x_t = φ·x_{t−1} + e_t``: with ``ρ_k = φ^k`` and
``f(b) = 1 + 2·Σ_{k<b}(1 − k/b)·ρ_k`` (``b·var(mean of b)/γ₀``), the batch
variance of ``m`` batches of ``b`` about their common mean has the exact
expectation ``m/(m−1)·(f(b) − f(bm)/m)·γ₀`` and the sample variance
``n/(n−1)·(1 − f(n)/n)·γ₀``; so the estimator's expectation (to O(1/n), the
ratio of expectations) and its residual bias against the true factor
``f(n)/(E s²/γ₀)`` (≈ (1+φ)/(1−φ)) follow in closed form. Its spread is
bounded by the white-noise variance of the Richardson combination
(:func:`calibfit.windows._richardson_var`) over ``K`` window axes; the
check is ``|estimate − E| ≤ 4·sd`` (false failure 6e-5 per φ), and the
residual bias itself must stay below 4 % of the true factor.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from calibfit.recording import Recording
from calibfit.windows import WindowOptions, _richardson_var, window_stats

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


def _f(phi: float, b: int) -> float:
    k = np.arange(1, b)
    return float(1 + 2 * np.sum((1 - k / b) * phi**k))


def _expected_factor(phi: float, n: int, m: int) -> tuple[float, float]:
    """(expectation of the Richardson estimate, true factor n·var(mean)/E[s²])."""
    b = n // m
    s2 = n / (n - 1) * (1 - _f(phi, n) / n)
    r1 = m / (m - 1) * (_f(phi, b) - _f(phi, b * m) / m)
    h = m // 2
    r2 = h / (h - 1) * (_f(phi, 2 * b) - _f(phi, b * m) / h)
    return (2 * r2 - r1) / s2, _f(phi, n) / s2


def test_white_noise_false_alarm_rate_and_no_bias() -> None:
    rng = np.random.default_rng(3)
    m = WindowOptions().n_batches
    n_w, n, n_rec = 6, 600, 400
    K = 3 * n_w
    p_alarm = stats.chi2.sf((1 + 3 * np.sqrt(2 / (m - 1) / K)) * K * (m - 1), K * (m - 1))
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
    expected, true = _expected_factor(phi, n, m)
    assert abs(expected - true) / true < 0.04, (expected, true)  # residual bias, derived
    assert abs(true - (1 + phi) / (1 - phi)) / true < 0.03  # finite-n factor ≈ asymptotic
    sd = expected * np.sqrt(_richardson_var(m) / (3 * n_w))
    assert abs(est - expected) <= 4 * sd, (est, expected, sd, true)
    # plain batch means (the estimator before the Richardson step) are biased 25 % low at 0.9
    b = n // m
    old = m / (m - 1) * (_f(phi, b) - _f(phi, b * m) / m) / (n / (n - 1) * (1 - _f(phi, n) / n))
    if phi == 0.9:
        assert (true - old) / true > 0.2


def test_one_drifting_window_does_not_inflate_the_others() -> None:
    """A window whose samples drift (the sensor moved) keeps its own factor; the rest stay 1."""
    rng = np.random.default_rng(5)
    n_w, n = 20, 600
    x = rng.standard_normal((n_w * n, 3)) * 3.0
    x[7 * n : 8 * n] += np.linspace(0, 40, n)[:, None]  # a slow slide during one hold
    ws = _windows(x, n_w, n)
    assert ws[7].inflation > 10
    assert all(w.inflation == 1.0 for i, w in enumerate(ws) if i != 7)
