"""validate's expectation as a predictive distribution when the extra scatter τ is estimated.

A τ estimated from ν degrees of freedom (six faces: ν = 6) predicts a held-out
residual with Student-t tails: validate's covariance carries the fit's t
factor on the scatter part, and the 95 % region of a k-component residual is
``k·F₀.₉₅(k, ν)/t_factor`` (:func:`calibfit.checks.residuals.predictive_limit`).
"""

from __future__ import annotations

import dataclasses
import warnings

import numpy as np
from scipy import stats as sps

from calibfit.app.pipeline import FitOptions, collect_windows, fit_recordings
from calibfit.checks.residuals import predictive_limit, t_factor, window_accel
from calibfit.core import stats
from calibfit.core.errors import CalibfitWarning
from calibfit.core.gravity import MG
from data_synth import make_scenario

KW = {"bias_rw_mg": 0.0, "temperature_c": 25.0}
CHI2_3_95 = float(sps.chi2.ppf(0.95, 3))
T6 = (sps.t.ppf(0.975, 6) / sps.norm.ppf(0.975)) ** 2  # six faces: 18 equations, 12 terms


def _fit(name: str, seed: int, **kw):
    sc = make_scenario(name, seed=seed, unit_seed=seed, **KW, **kw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibfitWarning)
        return sc, fit_recordings(sc.recordings, FitOptions(progress=False, seed=seed))


def _with_factor(cal, factor: float | None):
    """The same calibration with ``fit.extra_scatter.t_factor`` replaced (or the block gone)."""
    fit = dict(cal.fit)
    if factor is None:
        fit.pop("extra_scatter", None)
    else:
        fit["extra_scatter"] = {**fit["extra_scatter"], "t_factor": factor}
    return dataclasses.replace(cal, fit=fit)


def test_new_quantiles_agree_with_scipy_stats() -> None:
    for nu in (3.0, 6.0, 42.0):
        np.testing.assert_allclose(stats.f_ppf(0.95, 3, nu), sps.f.ppf(0.95, 3, nu), rtol=1e-9)
        np.testing.assert_allclose(stats.t_dof(0.975, sps.t.ppf(0.975, nu)), nu, rtol=1e-7)


def test_expectation_carries_the_t_factor_on_the_scatter_part() -> None:
    sc, cal = _fit("hand-faces6-trusted", 2001)
    info = cal.fit["extra_scatter"]
    assert info["on"] and info["tilt_mg"] > 1.0
    np.testing.assert_allclose(t_factor(cal), T6, rtol=1e-6)
    tau, tilt = info["tau_mg"] * MG, info["tilt_mg"] * MG
    plain = _with_factor(cal, 1.0)
    for w in collect_windows(sc.recordings):
        a, c_t, _ = window_accel(cal, w, None)
        _, c_1, _ = window_accel(plain, w, None)
        u, g = a / np.linalg.norm(a), float(np.linalg.norm(a))
        # the whole difference is (t_factor − 1) × the scatter's covariance: τ²·I, the
        # tilt across the direction and its second order g·δθ²/2 along it
        scatter = (tau**2 * np.eye(3) + tilt**2 * (np.eye(3) - np.outer(u, u))
                   + tilt**4 / g**2 * np.outer(u, u))
        np.testing.assert_allclose(c_t - c_1, (T6 - 1.0) * scatter, rtol=1e-6,
                                   atol=1e-12 * np.abs(c_t).max())
    # the predictive region: exactly z² in one dimension, 3·F(3, 6)/t in three
    np.testing.assert_allclose(predictive_limit(cal, 1), sps.chi2.ppf(0.95, 1), rtol=1e-6)
    np.testing.assert_allclose(predictive_limit(cal, 3), 3 * sps.f.ppf(0.95, 3, 6) / T6,
                               rtol=1e-6)


def test_white_noise_expectation_is_unchanged_bit_for_bit() -> None:
    sc, cal = _fit("rig18", 7)
    assert not cal.fit["extra_scatter"]["on"] and t_factor(cal) == 1.0
    assert predictive_limit(cal, 3) == float(stats.chi2_ppf(0.95, 3))
    bare = _with_factor(cal, None)  # as a file without the extra-scatter block
    for w in collect_windows(sc.recordings):
        a, c, _ = window_accel(cal, w, None)
        a0, c0, _ = window_accel(bare, w, None)
        assert np.array_equal(a, a0) and np.array_equal(c, c0)


def test_six_trusted_faces_covered_by_the_predictive_region() -> None:
    """30 units of six hand faces (2° RMS) trusted as exact, held-out faces of a second session.

    The benchmark (100 units, seeds 2000–2099) measures 93.7 % in the
    predictive region, 92.3 % against χ²(3), 90.0 % without the t factor; 30
    units scatter by several % (the six faces of a unit share its τ̂), so
    the band here is wide and the order of the three is what is pinned.
    """
    pred, gauss, bare = [], [], []
    for u in range(30):
        seed = 3100 + u
        _, cal = _fit("hand-faces6-trusted", seed)
        held = make_scenario("hand-faces6-trusted", seed=seed + 50_000, unit_seed=seed, **KW)
        limit, plain = predictive_limit(cal, 3), _with_factor(cal, 1.0)
        for w in collect_windows(held.recordings):
            for c, out, lim in ((cal, pred, limit), (cal, gauss, CHI2_3_95),
                                (plain, bare, CHI2_3_95)):
                a, cov, _ = window_accel(c, w, None)
                d = a - w.g_local * w.reference
                out.append(float(d @ np.linalg.solve(cov, d)) <= lim)
    assert np.mean(pred) >= 0.88, np.mean(pred)
    assert np.mean(pred) >= np.mean(gauss) >= np.mean(bare), (pred, gauss, bare)
    assert np.mean(pred) > np.mean(bare)
