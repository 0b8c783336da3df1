"""Jacobians and Fisher information of the window-mean model.

Known orientation: each window mean obeys ``v = B_D + B − S∘(M⁻¹·g·r) + e``
with ``e ~ N(0, Σ)`` (three equations per window). Unknown orientation: each
window gives the one equation ``|K·(B_D + B − v)| = g``; its residual has
variance ``uᵀ·K·Σ·Kᵀ·u`` with ``u`` the unit specific force (first order; this
is the Schur complement of the full model with two nuisance angles per
window, so it is also the Cramér–Rao bound of that model).

Parameters are the 12 coefficient values in :data:`calibfit.core.model.COEFF_NAMES`
order; in the ``sensor-x-xy`` gauge the columns of ``M_XY, M_XZ, M_YZ`` are
zero and dropped with :data:`FREE_UNKNOWN`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core.errors import IdentifiabilityError
from calibfit.windows.static import StaticWindow

__all__ = [
    "FREE_KNOWN",
    "FREE_UNKNOWN",
    "check_covariances",
    "fisher",
    "jacobian_known",
    "jacobian_norm",
    "undetermined",
]

#: Indices of the fitted coefficients with known orientation (all 12).
FREE_KNOWN = tuple(range(12))
#: Indices of the fitted coefficients in the sensor-x-xy gauge (9).
FREE_UNKNOWN = tuple(i for i, n in enumerate(model.COEFF_NAMES) if n not in model.GAUGE_FIXED)
_M_INDEX = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))


def jacobian_known(
    values: NDArray[np.float64], g_ref: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Predicted window means and their Jacobian, known orientation.

    Parameters
    ----------
    values : ndarray, shape (12,)
        Coefficient values.
    g_ref : ndarray, shape (W, 3)
        ``g_local · reference`` of each window, m/s².

    Returns
    -------
    pred : ndarray, shape (W, 3)
        ``B + B_D`` is not included: ``pred = B − S∘(M⁻¹·g·r)``.
    jac : ndarray, shape (W, 3, 12)
        Derivative of ``pred`` with respect to ``values``.
    """
    M, S, B = model.unpack(values)
    Minv = np.linalg.inv(M)
    u = g_ref @ Minv.T  # (W,3) = M⁻¹ g r
    pred = B - S * u
    W = g_ref.shape[0]
    jac = np.zeros((W, 3, 12))
    SMinv = S[:, None] * Minv  # diag(S) M⁻¹
    for k, (a, b) in enumerate(_M_INDEX):
        # d(M⁻¹)/dM_ab = −M⁻¹ E_ab M⁻¹  →  d pred = diag(S) M⁻¹ e_a u_b
        jac[:, :, k] = SMinv[:, a][None, :] * u[:, b][:, None]
    for j in range(3):
        jac[:, j, 6 + j] = -u[:, j]
        jac[:, j, 9 + j] = 1.0
    return pred, jac


def jacobian_norm(
    values: NDArray[np.float64], means: NDArray[np.float64], b_d: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Specific-force norm of each window and its Jacobian, unknown orientation.

    Parameters
    ----------
    values : ndarray, shape (12,)
    means : ndarray, shape (W, 3)
        Window mean raw output.
    b_d : ndarray, shape (W, 3) or (3,)

    Returns
    -------
    norm : ndarray, shape (W,)
        ``|A|`` with ``A = K·(B_D + B − v)``.
    jac : ndarray, shape (W, 12)
        Derivative of ``norm`` with respect to ``values``.
    dnorm_dv : ndarray, shape (W, 3)
        Derivative of ``norm`` with respect to the window mean (for its variance).
    """
    M, S, B = model.unpack(values)
    K = model.k_from_ms(M, S)
    w = b_d + B - means  # (W,3)
    a = w @ K.T
    norm = np.linalg.norm(a, axis=1)
    u = a / norm[:, None]
    jac = np.zeros((means.shape[0], 12))
    for k, (i, j) in enumerate(_M_INDEX):
        jac[:, k] = u[:, i] * w[:, j] / S[j]
    for j in range(3):
        jac[:, 6 + j] = -(u @ M[:, j]) * w[:, j] / S[j] ** 2
    uK = u @ K  # (W,3)
    jac[:, 9:12] = uK
    return norm, jac, -uK


def fisher(
    values: NDArray[np.float64],
    means: NDArray[np.float64],
    covs: NDArray[np.float64],
    *,
    g_ref: NDArray[np.float64] | None = None,
    b_d: NDArray[np.float64] | None = None,
) -> NDArray[np.float64]:
    """Fisher information of the window means about the 12 coefficient values.

    Parameters
    ----------
    values : ndarray, shape (12,)
        Where to evaluate (the truth for a Cramér–Rao bound, the estimate for
        a Laplace covariance).
    means : ndarray, shape (W, 3)
        Window means (used only with unknown orientation).
    covs : ndarray, shape (W, 3, 3)
        Covariance of each window mean.
    g_ref : ndarray, shape (W, 3), optional
        Known orientation: ``g·reference`` per window. None: unknown orientation.
    b_d : ndarray, shape (W, 3) or (3,), optional
        Device offsets (unknown orientation).

    Returns
    -------
    ndarray, shape (12, 12)
        In the unknown case the gauge-fixed rows and columns are zero.
    """
    if g_ref is not None:
        _, jac = jacobian_known(values, g_ref)
        winv = np.linalg.inv(covs)
        return np.einsum("wip,wij,wjq->pq", jac, winv, jac)
    _, jac, dv = jacobian_norm(values, means, np.zeros(3) if b_d is None else b_d)
    var = np.einsum("wi,wij,wj->w", dv, covs, dv)
    F = (jac / var[:, None]).T @ jac
    mask = np.zeros(12, bool)
    mask[list(FREE_UNKNOWN)] = True
    F[~mask, :] = 0.0
    F[:, ~mask] = 0.0
    return F


def check_covariances(windows: Sequence[StaticWindow]) -> None:
    """Refuse windows whose mean has no usable covariance (it cannot be weighted).

    A zero variance on an axis means the axis did not change over the whole
    window: stuck, disconnected, saturated, or noise below one count of
    resolution; a non-finite one means broken data.

    Parameters
    ----------
    windows : sequence of StaticWindow

    Raises
    ------
    IdentifiabilityError
    """
    if not windows:
        return
    means = np.array([w.mean for w in windows], dtype=float)
    covs = np.array([w.cov_mean for w in windows], dtype=float)
    bad_mean = ~np.all(np.isfinite(means), axis=1)
    diag = np.diagonal(covs, axis1=1, axis2=2)
    ok = np.all(np.isfinite(covs), axis=(1, 2)) & np.all(diag > 0, axis=1) & ~bad_mean
    # Cholesky lets an exactly singular matrix pass by rounding: use eigenvalues
    if np.any(ok):
        ev = np.linalg.eigvalsh(0.5 * (covs[ok] + np.swapaxes(covs[ok], 1, 2)))
        ok[np.flatnonzero(ok)] = ev[:, 0] > 1e-12 * ev[:, -1]
    if np.all(ok):
        return
    i = int(np.flatnonzero(~ok)[0])
    w = windows[i]
    where_ = {"file": getattr(w, "source", None) or None,
              "recording": getattr(w, "recording", None), "field": "raw"}
    if bad_mean[i]:
        raise IdentifiabilityError(
            f"static window {w.key} has a non-finite mean", **where_
        )
    axes = [a for a, d in zip("xyz", diag[i], strict=True) if not (np.isfinite(d) and d > 0)]
    what = (
        f"raw_{'/'.join(axes)} did not change at all"
        if axes
        else "the three axes move together exactly (a singular covariance)"
    )
    raise IdentifiabilityError(
        f"static window {w.key}: {what}, so its noise cannot be "
        "estimated (a stuck or saturated axis, or noise below the output resolution)",
        **where_,
    )


def undetermined(
    F: NDArray[np.float64], free: Sequence[int], scale: NDArray[np.float64], rtol: float = 1e-9
) -> list[str]:
    """Names of the coefficients that a (near-)singular Fisher matrix leaves open.

    Parameters
    ----------
    F : ndarray, shape (12, 12)
    free : sequence of int
        Indices of the fitted coefficients.
    scale : ndarray, shape (12,)
        Typical magnitude of each coefficient (to compare unlike units).
    rtol : float
        Eigenvalues below ``rtol`` times the largest count as zero.

    Returns
    -------
    list of str
        Empty when the design determines every free coefficient.
    """
    idx = np.asarray(free)
    D = scale[idx]
    Fs = F[np.ix_(idx, idx)] * np.outer(D, D)
    if not np.all(np.isfinite(Fs)):
        return [model.COEFF_NAMES[i] for i in idx]
    try:
        w, V = np.linalg.eigh(Fs)
    except np.linalg.LinAlgError:
        return [model.COEFF_NAMES[i] for i in idx]
    null = V[:, w < rtol * max(w.max(), 1e-300)]
    if null.size == 0:
        return []
    weight = np.sqrt(np.sum(null**2, axis=1))
    return [model.COEFF_NAMES[i] for i, wt in zip(idx, weight, strict=True) if wt > 0.1]
