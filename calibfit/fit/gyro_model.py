"""The hand-tumble gyroscope model: residuals, exact Jacobians, and their covariance.

Parameters ``p = (K, c)``: ``K = M·diag(1/S)`` (9 numbers, row-major) and
``c = B_D + B`` (3), so the calibrated rate is ``ω = K·(c − V)``. Two kinds of
residual, stacked static windows first:

- static window ``w``: ``c − m_w − K⁻¹·e_w`` (raw units: the rate
  ``K·(c − m_w)`` should be the Earth's ``e_w``), ``m_w`` the raw window mean
  and ``e_w`` the Earth's rate in the body (zero when the site is not given);
  covariance ``Σ_m,w + τ²·I``, ``τ²`` the bias wander between windows beyond
  white noise. In raw units the covariance does not depend on ``K``, so
  the weights cannot reward shrinking the scale.
- motion from window ``i`` to window ``j``: ``Tᵀ·(u_j − Rᵀ·u_i)`` (2 numbers,
  rad), ``R`` the product of exponentials of the corrected rate over the
  motion (:func:`calibfit.fit.so3.rate_sensitivity`), ``u`` the accelerometer's
  up directions, ``T`` an orthonormal basis of the plane normal to ``u_j``.
  The gyroscope integrates the rotation against inertial space; the
  accelerometer sees it against the Earth, which turned by ``e_i·Δt`` under
  the motion: ``Rᵀ`` is applied to ``exp(Δt·e_i)·u_i`` (only the horizontal
  part of ``e_i`` moves ``u_i``).

The residuals' covariance ``Σ`` holds the gyroscope's white noise integrated
through the motion (``Σ_k G_k·K·Σ_V·Kᵀ·G_kᵀ``), the bias wander over a motion,
and the accelerometer's direction covariance mapped through ``∂r/∂u`` (which
correlates the two motions that share a window, and every motion through the
accelerometer's calibration error). The fit whitens by ``chol(Σ)``: this is
the model whose Fisher information ``JᵀΣ⁻¹J`` is the Cramér–Rao bound the
benchmark quotes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.fit import so3
from calibfit.fit.gravity_directions import GravityDirections

__all__ = ["GyroProblem", "Motion", "basis_normal", "jacobian_values", "motion_rotation",
           "residual_covariance", "residuals", "split", "values_from_p"]


@dataclass(frozen=True)
class Motion:
    """The samples of one motion, from the last sample of window ``i`` to the first of ``j``.

    Attributes
    ----------
    i, j : int
        Window indices.
    time : ndarray, shape (n,)
    raw : ndarray, shape (n, 3)
        Raw gyroscope samples.
    """

    i: int
    j: int
    time: NDArray[np.float64]
    raw: NDArray[np.float64]

    @property
    def duration_s(self) -> float:
        """Seconds integrated."""
        return float(self.time[-1] - self.time[0])


@dataclass(frozen=True)
class GyroProblem:
    """Everything the fit needs, reduced from one recording.

    Attributes
    ----------
    motions : tuple of Motion
    static_mean : ndarray, shape (W, 3)
        Raw gyroscope mean of each static window.
    static_cov : ndarray, shape (W, 3, 3)
        Covariance of those means (white noise).
    sample_cov : ndarray, shape (3, 3)
        Per-sample raw covariance, pooled over the windows.
    tau2 : ndarray, shape (3,)
        Bias wander variance between windows beyond white noise, raw units².
    dirs : GravityDirections
    earth : ndarray, shape (W, 3)
        The Earth's rate in the body frame of each window, rad/s.
    """

    motions: tuple[Motion, ...]
    static_mean: NDArray[np.float64]
    static_cov: NDArray[np.float64]
    sample_cov: NDArray[np.float64]
    tau2: NDArray[np.float64]
    dirs: GravityDirections
    earth: NDArray[np.float64]

    @property
    def n_windows(self) -> int:
        """Static windows."""
        return len(self.static_mean)


def split(p: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``K`` (3×3) and ``c`` (3) from the parameter vector."""
    return p[:9].reshape(3, 3), p[9:12]


def basis_normal(u: NDArray[np.float64]) -> NDArray[np.float64]:
    """Orthonormal 3×2 basis of the plane normal to unit vector ``u``."""
    a = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(u, e1)], axis=1)


def motion_rotation(p: NDArray[np.float64], m: Motion,
                    earth: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """``R`` of one motion under ``p``; against the Earth when its rates ``earth`` are given."""
    K, c = split(p)
    R = so3.integrate_rate(m.time, (c - m.raw) @ K.T)
    return R if earth is None else so3.exp(-earth[m.i] * m.duration_s) @ R


def residuals(p: NDArray[np.float64], prob: GyroProblem, active: NDArray[np.bool_],
              jac: bool = True) -> tuple[NDArray[np.float64], NDArray[np.float64] | None,
                                          list[NDArray[np.float64]]]:
    """Stacked residuals, their Jacobian in ``p``, and the motions' ``∂r/∂ε`` blocks.

    Parameters
    ----------
    p : ndarray, shape (12,)
    prob : GyroProblem
    active : ndarray of bool, shape (n_motions,)
        Motions used.
    jac : bool
        Also compute the Jacobian (and the per-motion sensitivities).

    Returns
    -------
    r : ndarray, shape (3W + 2M,)
    J : ndarray, shape (3W + 2M, 12) or None
    extra : list of ndarray
        Per active motion ``(dr/dε (2×3), ΣG·K (3×3), noise cov of ε (3×3), R)``
        stacked as one (3, 3, 4)-like tuple; used by :func:`residual_covariance`.
    """
    K, c = split(p)
    W = prob.n_windows
    Ki = np.linalg.inv(K)
    y = prob.earth @ Ki.T  # K⁻¹·e_w: the Earth's rate in raw units
    r_s = c - prob.static_mean - y
    rows = [r_s.ravel()]
    jrows = []
    extra: list[NDArray[np.float64]] = []
    if jac:
        Js = np.zeros((W, 3, 12))
        for a in range(3):  # ∂(−K⁻¹e)/∂K_ab = K⁻¹[:, a]·y_b
            Js[:, :, 3 * a:3 * a + 3] = Ki[None, :, a, None] * y[:, None, :]
        Js[:, :, 9:] = np.eye(3)
        jrows.append(Js.reshape(3 * W, 12))
    u = prob.dirs.u
    for m, on in zip(prob.motions, active, strict=True):
        if not on:
            continue
        T = basis_normal(u[m.j])
        w = c - m.raw
        rate = w @ K.T
        if jac:
            R, G = so3.rate_sensitivity(m.time, rate)
        else:
            R = so3.integrate_rate(m.time, rate)
        Ei = so3.exp(prob.earth[m.i] * m.duration_s)  # the Earth turned under the motion
        v = R.T @ Ei @ u[m.i]
        rows.append(T.T @ (u[m.j] - v))
        if jac:
            dr_de = -T.T @ so3.hat(v)
            de_dK = np.einsum("kxa,kb->xab", G, w).reshape(3, 9)
            sumGK = G.sum(axis=0) @ K
            jrows.append(dr_de @ np.concatenate([de_dK, sumGK], axis=1))
            GK = G @ K
            extra.append(np.stack([np.vstack([dr_de, np.zeros(3)]), sumGK,
                                   np.einsum("kij,jl,kml->im", GK, prob.sample_cov, GK),
                                   Ei.T @ R]))
    r = np.concatenate(rows)
    return r, (np.concatenate(jrows) if jac else None), extra


def residual_covariance(p: NDArray[np.float64], prob: GyroProblem, active: NDArray[np.bool_],
                        extra: list[NDArray[np.float64]]) -> NDArray[np.float64]:
    """Covariance ``Σ`` of the stacked residuals (see the module docstring).

    Parameters
    ----------
    p : ndarray, shape (12,)
    prob : GyroProblem
    active : ndarray of bool
    extra : list
        From :func:`residuals` at the same ``p``.

    Returns
    -------
    ndarray, shape (3W + 2M, 3W + 2M)
    """
    W = prob.n_windows
    motions = [m for m, on in zip(prob.motions, active, strict=True) if on]
    n = 3 * W + 2 * len(motions)
    S = np.zeros((n, n))
    tau = np.diag(prob.tau2)
    for w in range(W):
        S[3 * w:3 * w + 3, 3 * w:3 * w + 3] = prob.static_cov[w] + tau
    Ju = np.zeros((n, 3 * W))
    u = prob.dirs.u
    for k, (m, ex) in enumerate(zip(motions, extra, strict=True)):
        dr_de, sumGK, cov_e, R = ex[0][:2], ex[1], ex[2], ex[3]
        s = 3 * W + 2 * k
        cov_e = cov_e + sumGK @ tau @ sumGK.T
        S[s:s + 2, s:s + 2] = dr_de @ cov_e @ dr_de.T
        T = basis_normal(u[m.j])
        Ju[s:s + 2, 3 * m.j:3 * m.j + 3] += T.T
        Ju[s:s + 2, 3 * m.i:3 * m.i + 3] -= T.T @ R.T
    S += Ju @ prob.dirs.cov @ Ju.T
    return (S + S.T) / 2.0


def values_from_p(p: NDArray[np.float64], b_d: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 12 contract coefficients (M, S, B) from ``p``."""
    K, c = split(p)
    S = 1.0 / np.diag(K)
    M = K * S[None, :]
    M[np.arange(3), np.arange(3)] = 1.0
    off = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    return np.concatenate([[M[i, j] for i, j in off], S, c - b_d])


def jacobian_values(p: NDArray[np.float64]) -> NDArray[np.float64]:
    """``∂(M, S, B)/∂p``, shape (12, 12), analytic."""
    K, _ = split(p)
    S = 1.0 / np.diag(K)
    Jv = np.zeros((12, 12))
    off = [(0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1)]
    for r, (i, j) in enumerate(off):  # M_ij = K_ij·S_j
        Jv[r, 3 * i + j] = S[j]
        Jv[r, 3 * j + j] = -K[i, j] * S[j] ** 2
    for j in range(3):
        Jv[6 + j, 3 * j + j] = -S[j] ** 2
        Jv[9 + j, 9 + j] = 1.0
    return Jv
