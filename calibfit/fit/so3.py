"""Rotations: SO(3) exponential and logarithm, and rate integration with its Jacobian.

Conventions
-----------
``hat(v)`` is the cross-product matrix, ``hat(v) @ w == cross(v, w)``. A body
with attitude ``C(t)`` (body to world) and body rate ``ω(t)`` obeys
``Ċ = C·hat(ω)``; the rotation from the body at ``t0`` to the body at ``t1`` is
``R = C(t0)ᵀ C(t1)``, so a fixed world vector seen in the body moves as
``u(t1) = Rᵀ u(t0)``.

:func:`integrate_rate` turns rate samples at their own time stamps into ``R``
as a product of exponentials, one per sample interval, each exactly a
rotation (no renormalisation, no drift off SO(3)). Over an interval the rate
is taken as linear between its two samples; the rotation vector of that
interval is then, to third order,

    φ_k = Δt·(ω_k + ω_{k+1})/2 + Δt²/12 · ω_k × ω_{k+1}

(the trapezoid and the coning term). :func:`rate_sensitivity` gives the
exact first-order change of ``R`` for a change of every rate sample, through
the right Jacobian of the exponential map, so the gyroscope fit has analytic
derivatives.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["exp", "hat", "integrate_rate", "log", "rate_sensitivity", "right_jacobian",
           "rotation_angle_deg", "step_vectors"]

_SMALL = 1e-8


def hat(v: ArrayLike) -> NDArray[np.float64]:
    """Cross-product matrices of vectors.

    Parameters
    ----------
    v : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    v = np.asarray(v, dtype=float)
    out = np.zeros((*v.shape[:-1], 3, 3))
    out[..., 0, 1], out[..., 0, 2] = -v[..., 2], v[..., 1]
    out[..., 1, 0], out[..., 1, 2] = v[..., 2], -v[..., 0]
    out[..., 2, 0], out[..., 2, 1] = -v[..., 1], v[..., 0]
    return out


def _coeffs(theta: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
    """``sin θ/θ``, ``(1 − cos θ)/θ²``, ``(θ − sin θ)/θ³``, by series below 1e-4 rad."""
    small = theta < 1e-4
    t = np.where(small, 1.0, theta)
    t2 = theta * theta
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(t) / t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(t)) / (t * t))
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (t - np.sin(t)) / (t * t * t))
    return a, b, c


def exp(phi: ArrayLike) -> NDArray[np.float64]:
    """Rotation matrices ``exp(hat(φ))`` (Rodrigues).

    Parameters
    ----------
    phi : array_like, shape (..., 3)
        Rotation vectors, rad.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    phi = np.asarray(phi, dtype=float)
    a, b, _ = _coeffs(np.linalg.norm(phi, axis=-1))
    H = hat(phi)
    return np.eye(3) + a[..., None, None] * H + b[..., None, None] * (H @ H)


def right_jacobian(phi: ArrayLike) -> NDArray[np.float64]:
    """Right Jacobian ``J_r(φ)``: ``exp(φ + δ) ≈ exp(φ)·exp(J_r(φ)·δ)``.

    Parameters
    ----------
    phi : array_like, shape (..., 3)

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    phi = np.asarray(phi, dtype=float)
    _, b, c = _coeffs(np.linalg.norm(phi, axis=-1))
    H = hat(phi)
    return np.eye(3) - b[..., None, None] * H + c[..., None, None] * (H @ H)


def log(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector of a rotation matrix (inverse of :func:`exp`, angle in [0, π]).

    Parameters
    ----------
    R : array_like, shape (3, 3)

    Returns
    -------
    ndarray, shape (3,)
    """
    R = np.asarray(R, dtype=float)
    cos = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-6:
        return w / 2.0
    if np.pi - theta < 1e-3:  # near π the antisymmetric part vanishes: use the symmetric
        B = (R + R.T) / 2.0 - cos * np.eye(3)
        axis = B[int(np.argmax(np.diag(B)))]
        axis = axis / np.linalg.norm(axis)
        if axis @ w < 0:
            axis = -axis
        return theta * axis
    return theta / (2.0 * np.sin(theta)) * w


def rotation_angle_deg(R: ArrayLike) -> float:
    """Angle of a rotation matrix, degrees."""
    R = np.asarray(R, dtype=float)
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def step_vectors(time: ArrayLike, rate: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector of each sample interval (trapezoid plus coning term).

    Parameters
    ----------
    time : array_like, shape (n,)
        Sample times, s (strictly increasing; the intervals may differ).
    rate : array_like, shape (n, 3)
        Body rate at those times, rad/s.

    Returns
    -------
    ndarray, shape (n − 1, 3)
    """
    t = np.asarray(time, dtype=float)
    w = np.asarray(rate, dtype=float)
    dt = np.diff(t)[:, None]
    return dt * (w[:-1] + w[1:]) / 2.0 + dt * dt / 12.0 * np.cross(w[:-1], w[1:])


def integrate_rate(time: ArrayLike, rate: ArrayLike) -> NDArray[np.float64]:
    """Rotation ``R = C(t_0)ᵀ C(t_{n−1})`` from body-rate samples.

    Parameters
    ----------
    time : array_like, shape (n,)
    rate : array_like, shape (n, 3)

    Returns
    -------
    ndarray, shape (3, 3)
    """
    E = exp(step_vectors(time, rate))
    while len(E) > 1:  # pairwise products, in order: log2(n) vectorised levels
        if len(E) % 2:
            E = np.concatenate([E, np.eye(3)[None]])
        E = E[0::2] @ E[1::2]
    return E[0] if len(E) else np.eye(3)


def rate_sensitivity(time: ArrayLike, rate: ArrayLike) -> tuple[NDArray[np.float64],
                                                                 NDArray[np.float64]]:
    """``R`` and how it moves with every rate sample.

    With ``R(ω + δω) = R·exp(ε)``, to first order ``ε = Σ_j G_j δω_j``.

    Parameters
    ----------
    time : array_like, shape (n,)
    rate : array_like, shape (n, 3)

    Returns
    -------
    R : ndarray, shape (3, 3)
    G : ndarray, shape (n, 3, 3)
        Sensitivity of the right perturbation ``ε`` to each sample's rate.

    Notes
    -----
    ``R = E_0 … E_{n−2}`` with ``E_k = exp(φ_k)``; a change ``δφ_k`` moves
    ``R`` by ``ε = P_kᵀ J_r(φ_k) δφ_k`` with ``P_k = E_{k+1} … E_{n−2}``, and
    ``δφ_k = A_k δω_k + B_k δω_{k+1}`` with ``A_k = Δt/2 − Δt²/12·hat(ω_{k+1})``,
    ``B_k = Δt/2 + Δt²/12·hat(ω_k)`` (from the coning term).
    """
    t = np.asarray(time, dtype=float)
    w = np.asarray(rate, dtype=float)
    phi = step_vectors(t, w)
    E = exp(phi)
    m = len(phi)
    P = np.empty((m, 3, 3))  # suffix products
    acc = np.eye(3)
    for k in range(m - 1, -1, -1):
        P[k] = acc
        acc = E[k] @ acc
    R = acc
    Q = np.einsum("kji,kjl->kil", P, right_jacobian(phi))  # P_kᵀ J_r(φ_k)
    dt = np.diff(t)[:, None, None]
    eye = np.eye(3)
    A = dt / 2.0 * eye - dt * dt / 12.0 * hat(w[1:])
    B = dt / 2.0 * eye + dt * dt / 12.0 * hat(w[:-1])
    G = np.zeros((len(t), 3, 3))
    G[:-1] += Q @ A
    G[1:] += Q @ B
    return R, G
