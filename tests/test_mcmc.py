"""emcee sampling of the linear stage-2 model: exactness, convergence rules, seeding.

Without extra scatter the stage-2 posterior is exactly Gaussian with the
weighted least-squares mean and covariance, so the sample mean and standard
deviation must match them within Monte Carlo error: ``σ/√ESS`` for a mean and
``σ/√(2·ESS)`` for a standard deviation, with ESS the effective sample size
the sampler reports (tests allow 4 of those errors).
"""

# ruff: noqa: NPY002  (the legacy global generator is what one test checks is untouched)
from __future__ import annotations

import warnings

import numpy as np
import pytest

from calibfit.core.errors import FitQualityWarning
from calibfit.fit.mcmc import MCMCOptions, sample_linear, wls

T = np.array([-40.0, -20.0, 0.0, 25.0, 45.0, 65.0, 85.0]) - 25.0
X = np.vander(T, 4, increasing=True)
NAMES = ("c0", "c1", "c2", "c3")


def _data(seed: int, scatter: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    var = (0.01 * (1 + rng.random(T.size))) ** 2
    y = X @ [-209.0, 0.03, 1e-4, -2e-7] + rng.normal(0, np.sqrt(var + scatter**2))
    return y, var


def test_wls_matches_normal_equations() -> None:
    y, var = _data(0)
    beta, cov = wls(X, y, var)
    W = np.diag(1 / var)
    np.testing.assert_allclose(cov, np.linalg.inv(X.T @ W @ X), rtol=1e-8)
    np.testing.assert_allclose(beta, cov @ X.T @ W @ y, rtol=1e-8)


def test_matches_analytic_gaussian_posterior() -> None:
    y, var = _data(1)
    post = sample_linear(X, y, var, rng=np.random.default_rng(2), names=NAMES)
    sd = np.sqrt(np.diag(post.cov_wls))
    ess = post.n_effective
    assert post.converged and post.n_steps >= 50 * post.tau.max()
    assert np.all(np.abs(post.samples.mean(axis=0) - post.mean_wls) < 4 * sd / np.sqrt(ess))
    assert np.all(np.abs(post.std / sd - 1) < 4 / np.sqrt(2 * ess))
    # the correlations too (the terms of a cubic are strongly correlated)
    c = np.corrcoef(post.samples, rowvar=False)
    c0 = post.cov_wls / np.outer(sd, sd)
    assert np.all(np.abs(c - c0) < 4 * (1 - c0**2) / np.sqrt(ess) + 1e-12)
    assert 0.1 < post.acceptance < 0.9
    assert post.burn_in == min(int(np.ceil(2 * post.tau.max())), post.n_steps // 2)
    assert post.thin == max(1, int(0.5 * post.tau.min()))


def test_seeded_and_no_global_state() -> None:
    y, var = _data(3)
    np.random.seed(123)
    state = np.random.get_state()[1].copy()
    a = sample_linear(X, y, var, rng=np.random.default_rng(9), names=NAMES)
    assert np.array_equal(np.random.get_state()[1], state)  # global generator untouched
    np.random.seed(456)  # a different global state changes nothing
    b = sample_linear(X, y, var, rng=np.random.default_rng(9), names=NAMES)
    assert np.array_equal(a.samples, b.samples)
    c = sample_linear(X, y, var, rng=np.random.default_rng(10), names=NAMES)
    assert not np.array_equal(a.samples, c.samples)


def test_short_chain_warns_and_is_flagged() -> None:
    y, var = _data(4)
    opts = MCMCOptions(initial_steps=100, max_steps=200)
    with pytest.warns(FitQualityWarning, match="autocorrelation times long"):
        post = sample_linear(X, y, var, rng=np.random.default_rng(0), names=NAMES, options=opts,
                             label="S_X")
    assert not post.converged and post.n_steps == 200
    assert post.warnings and "S_X" in post.warnings[0]


def test_extends_chain_until_long_enough() -> None:
    y, var = _data(5)
    opts = MCMCOptions(initial_steps=100, tau_factor=50, max_steps=20000)
    with warnings.catch_warnings():
        warnings.simplefilter("error", FitQualityWarning)
        post = sample_linear(X, y, var, rng=np.random.default_rng(1), names=NAMES, options=opts)
    assert post.n_steps > 100 and post.converged


def test_extra_scatter() -> None:
    # true scatter 20× the stage-1 noise: the scatter posterior finds it and the intervals widen
    y, var = _data(6, scatter=0.2)
    post = sample_linear(X, y, var, rng=np.random.default_rng(3), names=NAMES,
                         extra_scatter=True)
    assert post.names[-1] == "scatter"
    lo, hi = post.quantiles((0.005, 0.995))[:, -1]
    assert lo < 0.2 < hi and lo > 0.01
    assert np.all(post.std[:4] > 3 * np.sqrt(np.diag(post.cov_wls)))
    # too few degrees of freedom: refused with a warning, plain model sampled
    with pytest.warns(FitQualityWarning, match="extra scatter not sampled"):
        p2 = sample_linear(X[:5], y[:5], var[:5], rng=np.random.default_rng(3), names=NAMES,
                           extra_scatter=True)
    assert p2.names == NAMES
