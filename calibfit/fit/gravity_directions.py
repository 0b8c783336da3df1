"""Gravity's direction in each static window, from a calibrated accelerometer, with its covariance.

A hand-tumble gyroscope fit is referred to the accelerometer: in window ``w``
the calibrated specific force ``A_w = K_a·(c_a − m_w)`` (``K_a = M·diag(1/S)``,
``c_a = B_D + B``, ``m_w`` the raw window mean) points up, and its unit
vector ``u_w`` is the direction the gyroscope's rotations must carry from one
window to the next. ``u_w`` is uncertain for two reasons, and both enter the
gyroscope's weights and its Cramér–Rao bound:

- the window mean's noise ``Σ_m,w`` (independent between windows);
- the accelerometer calibration's error, shared by every window.

When the accelerometer was fitted from the same windows (one recording gives
both files), its error is itself a linear function of the window means:
linearising the norm fit ``|A_w| = g`` at its maximum-likelihood solution,
``δθ̂_a = P·δm`` with ``P = −(JᵀWJ)⁻¹JᵀW·D``; then
``δu = (G + H·P)·δm`` exactly to first order. With an accelerometer file from
another recording, the two errors are independent and
``Σ_u = G·Σ_m·Gᵀ + H·Σ_a·Hᵀ``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model

__all__ = ["GravityDirections", "gravity_directions"]


@dataclass(frozen=True)
class GravityDirections:
    """Unit 'up' vectors of the static windows in the accelerometer's frame.

    Attributes
    ----------
    u : ndarray, shape (W, 3)
    cov : ndarray, shape (3W, 3W)
        Joint covariance of the stacked ``u`` (windows correlated through the
        accelerometer calibration).
    """

    u: NDArray[np.float64]
    cov: NDArray[np.float64]


def _accel(values: NDArray[np.float64], b_d: NDArray[np.float64],
           means: NDArray[np.float64]) -> NDArray[np.float64]:
    M, S, B = model.unpack(values)
    return ((b_d + B - means) / S) @ M.T


def _free(accel_cov: NDArray[np.float64] | None, values: NDArray[np.float64],
          frame: str) -> NDArray[np.bool_]:
    free = np.ones(12, dtype=bool)
    if frame == "sensor-x-xy":
        for name in model.GAUGE_FIXED:
            free[model.COEFF_NAMES.index(name)] = False
    if accel_cov is not None:
        free &= np.diag(accel_cov) > 0
    return free


def gravity_directions(means: NDArray[np.float64], cov_means: NDArray[np.float64],
                       accel_values: NDArray[np.float64], accel_b_d: NDArray[np.float64], *,
                       accel_cov: NDArray[np.float64] | None = None, frame: str = "sensor-x-xy",
                       same_data: bool = False) -> GravityDirections:
    """Directions ``u_w`` and their joint covariance.

    Parameters
    ----------
    means : ndarray, shape (W, 3)
        Raw accelerometer window means.
    cov_means : ndarray, shape (W, 3, 3)
        Their covariances.
    accel_values : ndarray, shape (12,)
        Accelerometer coefficients at the windows' temperature.
    accel_b_d : ndarray, shape (3,)
    accel_cov : ndarray, shape (12, 12), optional
        Covariance of ``accel_values`` (from another recording's fit); ignored
        with ``same_data``.
    frame : str
        The accelerometer calibration's frame (its gauge-fixed terms are not free).
    same_data : bool
        The accelerometer was fitted (norm model, maximum likelihood) from
        exactly these windows: propagate through the fit's linearisation.

    Returns
    -------
    GravityDirections
    """
    means = np.asarray(means, dtype=float)
    W = len(means)
    vals = np.asarray(accel_values, dtype=float)
    bd = np.broadcast_to(np.asarray(accel_b_d, dtype=float), 3)
    A = _accel(vals, bd, means)
    norm = np.linalg.norm(A, axis=1)
    u = A / norm[:, None]
    M, S, _ = model.unpack(vals)
    K = model.k_from_ms(M, S)
    proj = (np.eye(3) - u[:, :, None] * u[:, None, :]) / norm[:, None, None]  # du/dA
    G = np.zeros((3 * W, 3 * W))
    for w in range(W):
        G[3 * w:3 * w + 3, 3 * w:3 * w + 3] = -proj[w] @ K
    # dA/dθ_a by central differences (the model is smooth, steps relative)
    dA = np.empty((W, 3, 12))
    ref = np.concatenate([np.ones(6), np.abs(vals[6:9]), 0.01 * np.abs(vals[6:9])])
    steps = 1e-6 * np.maximum(np.abs(vals), ref)
    for k, h in enumerate(steps):
        e = np.zeros(12)
        e[k] = h
        dA[:, :, k] = (_accel(vals + e, bd, means) - _accel(vals - e, bd, means)) / (2 * h)
    H = np.einsum("wij,wjk->wik", proj, dA).reshape(3 * W, 12)
    Sm = np.zeros((3 * W, 3 * W))
    for w in range(W):
        Sm[3 * w:3 * w + 3, 3 * w:3 * w + 3] = cov_means[w]
    free = _free(None if same_data else accel_cov, vals, frame)
    if same_data:
        J = np.einsum("wi,wik->wk", u, dA)[:, free]  # d|A_w|/dθ
        D = np.zeros((W, 3 * W))
        for w in range(W):
            D[w, 3 * w:3 * w + 3] = -u[w] @ K
        uk = u @ K
        var = np.einsum("wi,wij,wj->w", uk, np.asarray(cov_means), uk)
        Jw = J / var[:, None]
        P = -np.linalg.solve(J.T @ Jw, Jw.T @ D)
        T = G + H[:, free] @ P
        cov = T @ Sm @ T.T
    else:
        cov = G @ Sm @ G.T
        if accel_cov is not None:
            Hf = H[:, free]
            cov = cov + Hf @ np.asarray(accel_cov)[np.ix_(free, free)] @ Hf.T
    return GravityDirections(u=u, cov=(cov + cov.T) / 2.0)
