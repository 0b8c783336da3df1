"""Known orientation: the exact generalised least-squares fit of a rig tumble.

The inverse model ``v = d + δ·(t − t̄) − g·L·r`` with ``L = diag(S)·M⁻¹`` and
``d = B_D + B`` is linear in ``(L, d, δ)`` and its noise is additive on the
window mean, so generalised least squares weighted by each window's
covariance is the exact maximum-likelihood estimate; ``(M, S, B)`` follow by
the exact conversion, and by invariance they are the ML estimate too.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.fit.design import Design

__all__ = ["solve_known"]


def solve_known(design: Design) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Exact GLS in (L, d, δ), converted to coefficient values; and the drift (raw/s).

    Parameters
    ----------
    design : Design
        With known orientation.

    Returns
    -------
    values : ndarray, shape (12,)
    drift : ndarray, shape (drift.n,)
    """
    windows, drift = design.windows, design.drift
    means, covs, bd, g = design.arrays
    r = np.array([w.reference for w in windows]) * g[:, None]
    W = r.shape[0]
    idx, dt = drift.design(windows)
    X = np.zeros((W, 3, 12 + drift.n))
    for j in range(3):
        X[:, j, 3 * j : 3 * j + 3] = -r
        X[:, j, 9 + j] = 1.0
        has = idx >= 0
        X[np.flatnonzero(has), j, 12 + 3 * idx[has] + j] = dt[has]
    winv = np.linalg.inv(covs)
    A = np.einsum("wip,wij,wjq->pq", X, winv, X)
    b = np.einsum("wip,wij,wj->p", X, winv, means - bd)
    theta = np.linalg.solve(A, b)
    L = theta[:9].reshape(3, 3)
    M, S = model.ms_from_k(np.linalg.inv(L))
    return model.pack(M, S, theta[9:12]), theta[12:]
