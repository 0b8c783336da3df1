"""The window model of a tumble :class:`~calibfit.fit.design.Design` at given coefficients.

Known orientation: each window mean obeys ``v = B_D + B + δ·(t − t̄) − S∘(M⁻¹·g·r)``
with the window-mean covariance ``Σ``; residuals are whitened by the Cholesky
factor of ``Σ``. Unknown orientation: one equation per window, the field's
magnitude ``|K·(B_D + B + δ·(t − t̄) − v)| − g``, whitened by its first-order
standard deviation ``√(uᵀ·K·Σ·Kᵀ·u)``. The parameters are the 12 coefficient
values then the drift terms ``δ`` (raw units per second).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.fit.design import Design, field_vectors
from calibfit.fit.fisher import jacobian_known, jacobian_norm

__all__ = ["evaluate", "information", "invertible", "norm_model", "residuals"]

_F = NDArray[np.float64]


def evaluate(design: Design, values: _F, dvec: _F) -> tuple[_F, _F, _F]:
    """Whitened residuals and Jacobian over (12 coefficients, drift terms).

    Returns
    -------
    e : ndarray, shape (W, q)
        Residuals in units of the window noise (q = 3 known, 1 unknown).
    J : ndarray, shape (W, q, 12 + drift.n)
        Derivative of the (whitened) prediction.
    raw : ndarray, shape (W, q)
        Unwhitened residual (raw units known; field units of the norm unknown).
    """
    windows, drift = design.windows, design.drift
    if not design.known:
        e, J, sd = norm_model(design, values, dvec)
        return (e / sd)[:, None], (J / sd[:, None])[:, None, :], e[:, None]
    means, covs, bd, _g = design.arrays
    idx, dt = drift.design(windows)
    off = drift.offsets(windows, dvec)
    has = np.flatnonzero(idx >= 0)
    pred, jac = jacobian_known(values, field_vectors(windows))
    e = means - bd - off - pred
    J = np.zeros((len(windows), 3, 12 + drift.n))
    J[:, :, :12] = jac
    for j in range(3):
        J[has, j, 12 + 3 * idx[has] + j] = dt[has]
    C = np.linalg.cholesky(covs)
    ew = np.linalg.solve(C, e[:, :, None])[:, :, 0]
    Jw = np.linalg.solve(C, J)
    return ew, Jw, e


def norm_model(design: Design, values: _F, dvec: _F) -> tuple[_F, _F, _F]:
    """Unknown orientation: ``|A| − g``, its Jacobian (W, 12 + drift.n) and its std (W,)."""
    windows, drift = design.windows, design.drift
    means, covs, bd, g = design.arrays
    idx, dt = drift.design(windows)
    norm, jac, dv = jacobian_norm(values, means, bd + drift.offsets(windows, dvec))
    sd = np.sqrt(np.einsum("wi,wij,wj->w", dv, covs, dv))
    J = np.zeros((len(windows), 12 + drift.n))
    J[:, :12] = jac
    has = np.flatnonzero(idx >= 0)
    for k in range(3):  # ∂|K·(w + δ·dt)|/∂δ = (uᵀK)·dt: the bias column times dt
        J[has, 12 + 3 * idx[has] + k] = jac[has, 9 + k] * dt[has]
    return norm - g, J, sd


def residuals(design: Design, values: _F, dvec: _F) -> tuple[_F, _F | None, _F]:
    """Norm and reference residuals (residual units, mg) and each window's χ² contribution."""
    windows = design.windows
    means, _covs, bd, g = design.arrays
    M, S, B = model.unpack(values)
    K = model.k_from_ms(M, S)
    A = (bd + design.drift.offsets(windows, dvec) + B - means) @ K.T
    unit = design.field.residual_scale
    norm_mg = (np.linalg.norm(A, axis=1) - g) / unit
    ref_mg = None
    if design.known:
        ref_mg = np.linalg.norm(A - field_vectors(windows), axis=1) / unit
    e, _, _ = evaluate(design, values, dvec)
    return norm_mg, ref_mg, np.sum(e**2, axis=1)


def information(design: Design, values: _F, dvec: _F) -> tuple[_F, list[int], _F, _F]:
    """Fisher information over the free parameters, scaled to unit magnitudes.

    Returns (Fs, free, mag, J) with J the whitened Jacobian (W, q, P).
    """
    _, J, _ = evaluate(design, values, dvec)
    free = design.free
    Jf = J[:, :, free].reshape(-1, len(free))
    mag = design.scales(values)[free]
    Fs = (Jf * mag).T @ (Jf * mag)
    return Fs, free, mag, J


def invertible(Fs: _F) -> bool:
    """Whether a scaled information matrix is finite and safely invertible."""
    ev = np.linalg.eigvalsh(Fs)
    return bool(np.all(np.isfinite(Fs)) and ev.max() > 0 and ev.min() > 1e-13 * ev.max())
