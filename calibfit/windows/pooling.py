"""One noise covariance for a recording's windows when the data allow it.

Each window's per-sample covariance is estimated from its own samples, with a
relative sampling error of about ``√(2/ν)`` (``ν`` degrees of freedom). Used
as weights (generalised least squares) those errors cost accuracy when the
windows truly share one noise: the best weights are then the common
covariance, and the windows' own estimates only add noise to them (the
"feasible GLS" loss). So when the windows' sample covariances are consistent
with one covariance, every window uses the pooled one,
``S_p = Σ νᵢ·Sᵢ / Σ νᵢ``; a window whose noise differs (a vibrating hold, a
hold touched by hand) keeps its own.

The test (:func:`pool_noise`) is Box's M on the windows' sample covariances
with Box's χ² correction, together with the largest single-window
likelihood-ratio statistic against the pool (Bartlett-corrected, Bonferroni
over the windows: one noisy window among a hundred does not move Box's M
much). While either rejects at ``alpha`` the window with the largest
statistic is set aside and the test repeated on the rest. The degrees of
freedom of a window are ``(n − 1) / inflation``: the batch-means inflation
(:mod:`calibfit.windows.inflation`) counts how much the noise's correlation
shrinks the information of the window's samples, and is 1 exactly for white
noise, where ``n − 1`` is exact (a Wishart sample covariance).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import stats

__all__ = ["ALPHA", "PoolTest", "pool_noise"]

#: False-alarm rate of the homogeneity test (per recording).
ALPHA = 1e-3


@dataclass(frozen=True)
class PoolTest:
    """The pooling decision of one recording's windows.

    Attributes
    ----------
    candidates : int
        Windows tested (not saturated, no axis below the resolution, a
        positive-definite sample covariance).
    pooled : int
        Windows that use the pooled covariance (0 when fewer than 2 agree).
    box_m : float
        Box's corrected M statistic of the pooled windows (0 with fewer than 2).
    dof : int
        Its χ² degrees of freedom, ``6·(pooled − 1)``.
    p_value : float
        Its χ² upper-tail probability (1 with fewer than 2 windows).
    max_window_p : float
        The smallest single-window p-value among the pooled windows,
        Bonferroni-corrected (1 with fewer than 2).
    alpha : float
        The test's level.
    pooled_cov : ndarray, shape (3, 3) or None
        The pooled per-sample covariance ``S_p``, None when nothing was pooled.
    """

    candidates: int
    pooled: int
    box_m: float
    dof: int
    p_value: float
    max_window_p: float
    alpha: float
    pooled_cov: NDArray[np.float64] | None

    def to_dict(self) -> dict[str, float | int | None]:
        """JSON-ready numbers (without the covariance)."""
        return {"candidates": self.candidates, "pooled": self.pooled,
                "own": self.candidates - self.pooled, "box_m": self.box_m, "dof": self.dof,
                "p_value": self.p_value, "max_window_p": self.max_window_p,
                "alpha": self.alpha}


def _logdet(c: NDArray[np.float64]) -> float:
    sign, val = np.linalg.slogdet(c)
    return float(val) if sign > 0 else float("nan")


def _window_stats(covs: NDArray[np.float64], nu: NDArray[np.float64],
                  pooled: NDArray[np.float64]) -> NDArray[np.float64]:
    """Bartlett-corrected LR statistics ``ρᵢ·νᵢ·(tr(S_p⁻¹Sᵢ) − ln|S_p⁻¹Sᵢ| − p)``, ≈ χ²(6)."""
    p = covs.shape[1]
    inv = np.linalg.inv(pooled)
    prod = np.einsum("ij,wjk->wik", inv, covs)
    tr = np.einsum("wii->w", prod)
    _, ld = np.linalg.slogdet(prod)
    rho = 1.0 - (2 * p * p + 3 * p - 1) / (6.0 * nu * (p + 1))
    return rho * nu * (tr - ld - p)


def _box_m(covs: NDArray[np.float64], nu: NDArray[np.float64],
           pooled: NDArray[np.float64]) -> tuple[float, int]:
    """Box's M with his χ² correction, and its degrees of freedom."""
    k, p = covs.shape[0], covs.shape[1]
    _, ld = np.linalg.slogdet(covs)
    m = float(nu.sum() * _logdet(pooled) - nu @ ld)
    c = (np.sum(1.0 / nu) - 1.0 / nu.sum()) * (2 * p * p + 3 * p - 1) / (6.0 * (p + 1) * (k - 1))
    return max(0.0, float((1.0 - c) * m)), (k - 1) * p * (p + 1) // 2


def pool_noise(covs: Sequence[NDArray[np.float64]], dofs: Sequence[float],
               eligible: Sequence[bool], alpha: float = ALPHA
               ) -> tuple[NDArray[np.bool_], PoolTest]:
    """Which windows share one noise covariance, and the pooled covariance.

    Parameters
    ----------
    covs : sequence of ndarray, shape (3, 3)
        Per-sample covariance of each window.
    dofs : sequence of float
        Degrees of freedom of each (``(n − 1) / inflation``).
    eligible : sequence of bool
        Windows that may be pooled; the others are never tested.
    alpha : float
        Level of the homogeneity test.

    Returns
    -------
    pooled : ndarray of bool, shape (W,)
        Windows that use ``PoolTest.pooled_cov``.
    test : PoolTest
    """
    W = len(covs)
    c = np.array(covs, dtype=float).reshape(W, 3, 3)
    nu = np.asarray(dofs, dtype=float)
    ok = np.asarray(eligible, dtype=bool) & (nu > 4)  # ρᵢ > 0 and a Wishart with ν > p
    ok &= np.all(np.isfinite(c), axis=(1, 2)) & np.isfinite(nu)
    if ok.any():
        ok[ok] = np.all(np.linalg.eigvalsh(c[ok]) > 0, axis=1)
    cand = np.flatnonzero(ok)
    keep = ok.copy()
    none = PoolTest(len(cand), 0, 0.0, 0, 1.0, 1.0, alpha, None)
    while keep.sum() >= 2:
        idx = np.flatnonzero(keep)
        sp = np.tensordot(nu[idx], c[idx], axes=1) / nu[idx].sum()
        stat, dof = _box_m(c[idx], nu[idx], sp)
        p_box = float(stats.chi2_sf(stat, dof))
        lr = _window_stats(c[idx], nu[idx], sp)
        worst = int(np.argmax(lr))
        p_one = min(1.0, float(stats.chi2_sf(lr[worst], 6)) * idx.size)
        if p_box >= alpha and p_one >= alpha:
            return keep, PoolTest(len(cand), int(idx.size), stat, dof, p_box, p_one, alpha, sp)
        keep[idx[worst]] = False
    return np.zeros(W, dtype=bool), none
