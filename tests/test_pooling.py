"""Pooling of the windows' noise covariances (``calibfit.windows.pooling``).

Tolerances
----------
White noise: a window's sample covariance from ``n`` samples is Wishart with
``ν = n − 1`` degrees of freedom, so the pooled covariance ``S_p`` of windows
sharing ``Σ`` is Wishart with ``Σν`` and each diagonal element has relative
standard deviation ``√(2/Σν)``; the check is 4 of those (false failure 6e-5
per element). Each of the test's two parts rejects a homogeneous recording
with probability at most ``alpha`` (Box's χ² approximation, the Bonferroni
bound), so over ``R`` independent recordings at most ``2·alpha·R`` are
expected to pool nothing or not everything; the check allows 5 at an expected
≤ 1 (Poisson tail 6e-4). A window with 3× the noise (9× the variance) has a
likelihood-ratio statistic ``ν·(3·9 − 3·ln 9 − 3)`` ≈ 17·ν against the pool,
thousands of times its χ²(6) critical value at ``ν`` ≈ 300: it is always told.
AR(1) noise: the window's dof ``(n − 1)/inflation`` is below the sample
covariance's effective dof (for AR(1), ``n·(1 − φ²)/(1 + φ²)`` against
``n·(1 − φ)/(1 + φ)``), so the test is conservative there: homogeneous
correlated windows pool.
"""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from calibfit.core.recording import Recording
from calibfit.windows.pooling import ALPHA, pool_noise
from calibfit.windows.static import WindowOptions, window_stats

RATE = 200.0
SIGMA = np.array([[4.0, 0.6, -0.3], [0.6, 2.5, 0.2], [-0.3, 0.2, 1.0]])


def _recording(x: np.ndarray) -> Recording:
    return Recording(name="r", sensor_id="s", sample_rate_hz=RATE, raw_units="counts",
                     time=np.arange(x.shape[0]) / RATE, raw=x)  # fmt: skip


def _noise(rng: np.random.Generator, n: int, scale: float = 1.0) -> np.ndarray:
    return rng.standard_normal((n, 3)) @ np.linalg.cholesky(SIGMA).T * scale


def _stats(x: np.ndarray, lengths: list[int], **kw: object):
    edges = np.concatenate([[0], np.cumsum(lengths)])
    ranges = [(i, int(a), int(b)) for i, (a, b) in enumerate(itertools.pairwise(edges))]
    return window_stats(_recording(x), ranges, WindowOptions(**kw))  # type: ignore[arg-type]


def test_homogeneous_windows_of_different_lengths_share_the_pooled_covariance() -> None:
    rng = np.random.default_rng(1)
    lengths = [200 + 37 * i for i in range(18)]
    ws = _stats(np.concatenate([_noise(rng, n) for n in lengths]), lengths)
    assert all(w.pooled for w in ws)
    pool = ws[0].pool
    assert pool is not None and pool.pooled == pool.candidates == 18
    nu = np.array([w.n - 1 for w in ws], float)
    expect = np.tensordot(nu, np.array([w.sample_cov for w in ws]), axes=1) / nu.sum()
    np.testing.assert_allclose(pool.pooled_cov, expect, rtol=1e-12)
    rel = np.diag(pool.pooled_cov) / np.diag(SIGMA) - 1.0
    assert np.all(np.abs(rel) < 4 * np.sqrt(2 / nu.sum()))
    for w in ws:  # per-sample covariance pooled, divided by each window's own n
        np.testing.assert_allclose(w.cov_mean * w.n / w.inflation, pool.pooled_cov,
                                   rtol=1e-12)
        assert not np.allclose(w.sample_cov, pool.pooled_cov)  # its own is kept, unused


def test_one_window_with_three_times_the_noise_keeps_its_own() -> None:
    rng = np.random.default_rng(2)
    n, loud = 300, 7
    x = np.concatenate([_noise(rng, n, 3.0 if i == loud else 1.0) for i in range(18)])
    ws = _stats(x, [n] * 18)
    assert [w.pooled for w in ws] == [i != loud for i in range(18)]
    np.testing.assert_allclose(ws[loud].cov_mean, ws[loud].sample_cov * ws[loud].inflation / n,
                               rtol=1e-12)
    pool = ws[0].pool
    assert pool is not None and pool.pooled == 17 and pool.p_value >= ALPHA
    assert abs(ws[loud].cov_mean[0, 0] / ws[0].cov_mean[0, 0] - 9.0) < 4 * 9 * np.sqrt(2 / n)


def test_false_alarm_rate_on_homogeneous_recordings() -> None:
    rng = np.random.default_rng(3)
    R, W, n = 400, 18, 300
    nu = n - 1
    chol = np.linalg.cholesky(SIGMA)
    rejected = 0
    for _ in range(R):
        z = rng.standard_normal((W, nu, 3)) @ chol.T
        covs = np.einsum("wki,wkj->wij", z, z) / nu  # Wishart(ν, Σ)/ν
        keep, test = pool_noise(list(covs), [nu] * W, [True] * W)
        rejected += int(not keep.all())
        assert test.candidates == W
    assert rejected <= 5


def test_correlated_homogeneous_windows_pool() -> None:
    rng = np.random.default_rng(4)
    phi, n, W = 0.6, 400, 18
    pooled = 0
    for _ in range(10):
        e = _noise(rng, n * W)
        x = np.empty_like(e)
        x[0] = e[0]
        for t in range(1, x.shape[0]):
            x[t] = phi * x[t - 1] + e[t]
        ws = _stats(x, [n] * W)
        assert ws[0].inflation > 2.0  # the correlation is seen (≈ 4 at φ = 0.6)
        pooled += int(all(w.pooled for w in ws))
    assert pooled == 10


def test_flat_axis_and_saturated_windows_keep_their_own() -> None:
    rng = np.random.default_rng(5)
    n = 300
    x = np.round(np.concatenate([_noise(rng, n) for _ in range(6)]) * 20.0)
    x[2 * n:3 * n, 2] = 7.0  # an axis that never moved: noise below the resolution
    ws = _stats(x, [n] * 6)
    assert [w.pooled for w in ws] == [True, True, False, True, True, True]
    assert ws[2].cov_mean[2, 2] == pytest.approx(1.0 / 12.0)  # rounding, resolution 1
    assert ws[2].cov_mean[0, 2] == 0.0
    assert ws[0].pool is not None and ws[0].pool.candidates == 5


def test_pooling_off_and_too_few_windows() -> None:
    rng = np.random.default_rng(6)
    x = np.concatenate([_noise(rng, 300) for _ in range(4)])
    ws = _stats(x, [300] * 4, noise_pooling=False)
    assert not any(w.pooled for w in ws) and ws[0].pool is None
    for w in ws:
        np.testing.assert_allclose(w.cov_mean, w.sample_cov * w.inflation / w.n, rtol=1e-12)
    one = _stats(x[:300], [300])
    assert not one[0].pooled and one[0].pool is not None and one[0].pool.pooled == 0


def test_fit_records_the_pooling(tmp_path, capsys) -> None:
    from calibfit.cli import main  # reason: the CLI entry point, as a user runs it
    rec = tmp_path / "rig.h5"
    assert main(["synth", "--scenario", "rig18", "--seed", "3", "-o", str(rec)]) == 0
    out = tmp_path / "c.json"
    assert main(["fit", str(rec), "-o", str(out), "--no-mcmc"]) == 0
    fit = json.loads(out.read_text())["fit"]
    row = fit["noise_pooling"]["recordings"]["tumble"]
    assert row["candidates"] == 18 and row["pooled"] + row["own"] == 18
    assert row["pooled_fitted"] == sum(w["noise"] == "pooled" for w in fit["windows"])
    off = tmp_path / "off.json"
    assert main(["fit", str(rec), "-o", str(off), "--no-mcmc", "--no-noise-pooling"]) == 0
    fit = json.loads(off.read_text())["fit"]
    assert "noise_pooling" not in fit and all(w["noise"] == "own" for w in fit["windows"])
    capsys.readouterr()


def test_recipe_key() -> None:
    from calibfit.app.recipe.schema import RecipeError, validate_schema  # reason: recipes only
    doc = {"inputs": {"fit": ["a.h5"]}, "outputs": {"coefficients": "c.json"}}
    validate_schema({**doc, "windows": {"noise_pooling": False}}, "r.toml")
    with pytest.raises(RecipeError, match=r"windows\.noise_pooling.*expected boolean"):
        validate_schema({**doc, "windows": {"noise_pooling": 3}}, "r.toml")
