"""How correlated a window's noise is: batch means, detrended, pooled over windows.

A window's mean is only as good as its noise is white. Batch means of the
window (detrended: a steady drift inside a hold is not noise) show the
correlation; pooled over every window and axis of a recording they give the
factor that inflates each window's covariance of the mean
(:func:`inflation_factors`), bias-corrected by a Richardson extrapolation over
two batch sizes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from calibfit.core import stats

__all__ = ["batch_ratio", "inflation_factors", "ratio_from_batch_means", "richardson_var"]


def _detrended_ss(xb: NDArray[np.float64]) -> NDArray[np.float64]:
    """Sum of squares of ``xb`` (shape (k, 3)) about its least-squares line in the row index.

    Under white noise of variance ``σ²`` per row it is ``σ²·χ²(k − 2)``, whatever the
    line: a linear trend of the samples makes the batch means exactly linear in
    the batch index, so it leaves no trace here.
    """
    k = xb.shape[0]
    t = np.arange(k, dtype=float) - (k - 1) / 2.0
    c = xb - xb.mean(axis=0)
    slope = (t @ c) / float(t @ t)
    e = c - t[:, None] * slope
    return np.square(e).sum(axis=0)


def ratio_from_batch_means(
    xb: NDArray[np.float64], b: int, var: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Detrended batch-means variance ratios at batch sizes ``b`` and ``2b`` (pairs merged).

    The batch means are taken about their least-squares line in the batch
    index (a steady drift inside the hold, such as the sensor's temperature
    moving along a ramp, does not make the window mean noisier: the model
    evaluates it at the window's mean temperature), with ``m − 2`` degrees
    of freedom at ``m`` batches, so under white noise each row has expectation 1.

    Parameters
    ----------
    xb : ndarray, shape (m, 3)
        Means of ``m`` consecutive batches of ``b`` samples (``m`` even).
    b : int
    var : ndarray, shape (3,)
        Per-sample variance of the window (not detrended: the same as the
        window's ``sample_cov`` diagonal, which the factor multiplies).

    Returns
    -------
    ndarray, shape (2, 3)
        Row 0: ``b·Σe²/(m − 2) / var`` over the residuals ``e`` of the ``m`` batch
        means about their line (≈ 1 if white); row 1 the same with the ``m/2``
        batches of ``2b`` (``m/2 − 2`` dof). NaN on an axis without variance;
        row 0 NaN with fewer than 3 batches, row 1 when ``m/2 < 3`` (a line
        through 2 points leaves nothing).
    """
    m = xb.shape[0] - xb.shape[0] % 2
    h = m // 2
    with np.errstate(divide="ignore", invalid="ignore"):
        k = xb.shape[0]
        r1 = _detrended_ss(xb) / (k - 2) * b / var if k >= 3 else np.full(3, np.nan)
        if h >= 3:
            x2 = xb[:m].reshape(h, 2, 3).mean(axis=1)
            r2 = _detrended_ss(x2) / (h - 2) * 2 * b / var
        else:
            r2 = np.full(3, np.nan)
    return np.where(var > 0, np.array([r1, r2]), np.nan)


def batch_ratio(x: NDArray[np.float64], n_batches: int) -> NDArray[np.float64] | None:
    """Batch-means ratios of one window at ``n_batches`` and ``n_batches/2`` batches.

    See :func:`ratio_from_batch_means`; None when a batch would hold fewer
    than 4 samples.
    """
    b = x.shape[0] // n_batches
    if b < 4:
        return None
    xb = x[: b * n_batches].reshape(n_batches, b, 3).mean(axis=1)
    return ratio_from_batch_means(xb, b, x.var(axis=0, ddof=1))


def richardson_var(m: int) -> float:
    """Variance of ``2·R(2b) − R(b)`` per window axis under white noise (``m`` batches of b).

    Detrended: the residuals of the ``h = m/2`` pair means about their line span
    a subspace of the residuals of the ``m`` batch means about theirs
    (orthogonal to the constant, the batch index and the within-pair
    alternation), so with ``Q ~ χ²(h − 2)`` their sum of squares and
    ``P ~ χ²(h)`` the rest, independent, ``R(b) = (Q + P)/(m − 2)`` and
    ``R(2b) = Q/(h − 2)``.
    """
    h = m // 2
    return (2.0 / (h - 2) - 1.0 / (m - 2)) ** 2 * 2 * (h - 2) + 2.0 * h / (m - 2) ** 2


def inflation_factors(
    ratios: Sequence[NDArray[np.float64] | None], n_batches: int
) -> NDArray[np.float64]:
    """Noise-correlation factor of each window, from its batch-means ratios.

    The ratios are detrended (:func:`ratio_from_batch_means`): a steady
    drift inside a window, a line in time, is not read as correlated noise.

    Detection: the ratios at ``n_batches`` batches, pooled over every window
    and axis, are compared with their white-noise value 1; unless the pooled
    mean exceeds ``1 + 3·se`` (``se = √(2/(m−2)/K)`` over ``K`` ratios, each
    ``χ²(m−2)/(m−2)`` under white noise; false alarm ≈ 0.0015) every factor is 1
    exactly.

    Estimate: batch means of ``b`` samples are biased low by ``Γ/b`` for a
    correlation of integrated moment ``Γ = Σ|k|·ρ_k`` (detrended, 14.1 instead
    of 19.3 for an AR(1) with φ = 0.9 and 16 batches of 37), so the factor is the
    Richardson extrapolation ``2·R(2b) − R(b)``, pooled, which removes that term
    (bias −2.2 % at φ = 0.9, < 0.4 % at φ ≤ 0.6, for 600-sample windows; the
    line removes a little of the slowest noise), at least 1. Under white noise
    ``R(b)`` and ``2·R(2b) − R(b)`` both have expectation 1.

    A window whose own ``R(b)`` is far above the pooled one (one-sided
    ``χ²(k·(m−2))`` test over its ``k`` axes at 10⁻³, Bonferroni over the
    windows: it wandered or moved during the hold) is left out of the pool
    and keeps its own, larger factor, so one bad window does not inflate all
    the others.

    Parameters
    ----------
    ratios : sequence of ndarray of shape (2, 3), or None
        Per window, as returned by :func:`batch_ratio` (None: too short to tell).
    n_batches : int

    Returns
    -------
    ndarray, shape (W,)
        ≥ 1; windows without ratios get the pooled factor.
    """
    W = len(ratios)
    out = np.ones(W)
    have = [i for i, r in enumerate(ratios) if r is not None and np.any(np.isfinite(r[0]))]
    if not have:
        return out
    m = n_batches - n_batches % 2
    rich_ok = m // 2 >= 3  # R(2b) needs 3 pair means about their line
    r1 = [np.asarray(ratios[i])[0] for i in have]
    r2 = [np.asarray(ratios[i])[1] for i in have]
    # per-window mean of R(b): under white noise ≈ χ²(k·(m−2))/(k·(m−2)), k finite axes
    own = np.array([float(np.nanmean(r)) for r in r1])
    k_ax = np.array([int(np.sum(np.isfinite(r))) for r in r1])
    keep = np.ones(len(have), bool)
    for _ in range(3):
        kept = [r for r, kp in zip(r1, keep, strict=True) if kp]
        pooled = float(np.nanmean(np.concatenate(kept)))
        dof = k_ax * (n_batches - 2)
        limit = pooled * stats.chi2_isf(1e-3 / len(have), dof) / dof
        new_keep = own <= limit
        if new_keep.sum() == 0 or np.array_equal(new_keep, keep):
            break
        keep = new_keep
    a1 = np.concatenate([r for r, kp in zip(r1, keep, strict=True) if kp])
    a2 = np.concatenate([r for r, kp in zip(r2, keep, strict=True) if kp])
    ok = np.isfinite(a1)
    if not ok.any():
        return out
    se = np.sqrt(2.0 / (n_batches - 2) / ok.sum())
    pooled = 1.0
    if float(np.mean(a1[ok])) > 1.0 + 3.0 * se:
        both = ok & np.isfinite(a2)
        rich = 2.0 * a2[both] - a1[both]
        pooled = max(1.0, float(np.mean(rich)) if rich_ok and rich.size else float(np.mean(a1[ok])))
    out[:] = pooled
    for j, i in enumerate(have):
        if not keep[j]:
            rr = np.asarray(ratios[i])
            fin = np.isfinite(rr[0]) & np.isfinite(rr[1])
            rich = float(np.mean(2.0 * rr[1][fin] - rr[0][fin])) if rich_ok and fin.any() else 1.0
            out[i] = max(pooled, own[j], rich)
    return out
