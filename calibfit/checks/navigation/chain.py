"""The seed's navigation chain: rotate into NED, remove gravity, integrate twice.

``f_NED = Cᵀ·A``; ``a_NED = f_NED + [0, 0, g]``; the seed's trapezoidal rule
with the real time steps, ``V_t = V_{t−1} + Δt_t·(A_t + A_{t−1})/2``,
``P_t = P_{t−1} + Δt_t·(V_t + V_{t−1})/2``, ``Δt_t = t_t − t_{t−1}``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "NavigationSolution",
    "integrate_trapezoid",
    "navigate",
    "noise_drift_sigma",
    "remove_gravity",
    "to_ned",
]


def to_ned(accel: ArrayLike, C: ArrayLike) -> NDArray[np.float64]:
    """``f_NED = Cᵀ·A`` for every sample.

    Parameters
    ----------
    accel : array_like, shape (N, 3)
        Calibrated specific force, platform frame, m/s².
    C : array_like, shape (N, 3, 3) or (3, 3)
        Orientation matrices (NED → platform).

    Returns
    -------
    ndarray, shape (N, 3)
    """
    A = np.asarray(accel, dtype=float)
    C = np.asarray(C, dtype=float)
    return np.einsum("...ji,...j->...i", C, A)


def remove_gravity(f_ned: ArrayLike, g: float) -> NDArray[np.float64]:
    """Linear acceleration ``a_NED = f_NED + [0, 0, g]`` (gravity points down, +z).

    Parameters
    ----------
    f_ned : array_like, shape (N, 3)
    g : float
        Local gravity, m/s².

    Returns
    -------
    ndarray, shape (N, 3)
    """
    return np.asarray(f_ned, dtype=float) + np.array([0.0, 0.0, float(g)])


def integrate_trapezoid(
    time: ArrayLike, accel: ArrayLike, v0: ArrayLike = 0.0, p0: ArrayLike = 0.0
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Velocity and position by the seed's trapezoidal rule with the real time steps.

    ``V_t = V_{t−1} + Δt_t·(A_t + A_{t−1})/2`` and
    ``P_t = P_{t−1} + Δt_t·(V_t + V_{t−1})/2`` with ``Δt_t = t_t − t_{t−1}``.

    Parameters
    ----------
    time : array_like, shape (N,)
        Seconds, strictly increasing (gaps are integrated across).
    accel : array_like, shape (N, 3)
        Linear acceleration, NED, m/s².
    v0, p0 : array_like of 3 or float
        Velocity and position at ``time[0]``.

    Returns
    -------
    velocity, position : ndarray, shape (N, 3)
    """
    t = np.asarray(time, dtype=float)
    a = np.asarray(accel, dtype=float)
    if a.ndim != 2 or a.shape[0] != t.shape[0]:
        raise ValueError(f"accel must have shape ({t.shape[0]}, k), got {a.shape}")
    dt = np.diff(t)[:, None]
    v = np.empty_like(a)
    v[0] = v0
    v[1:] = v[0] + np.cumsum(dt * (a[1:] + a[:-1]) / 2, axis=0)
    p = np.empty_like(a)
    p[0] = p0
    p[1:] = p[0] + np.cumsum(dt * (v[1:] + v[:-1]) / 2, axis=0)
    return v, p


@dataclass(frozen=True)
class NavigationSolution:
    """The navigation chain's output on one stretch of samples.

    Attributes
    ----------
    time : ndarray, shape (N,)
    f_ned, a_ned, velocity, position : ndarray, shape (N, 3)
        Specific force and linear acceleration in NED (m/s²), velocity (m/s)
        and position (m).
    """

    time: NDArray[np.float64]
    f_ned: NDArray[np.float64]
    a_ned: NDArray[np.float64]
    velocity: NDArray[np.float64]
    position: NDArray[np.float64]


def navigate(
    time: ArrayLike, accel: ArrayLike, attitude: ArrayLike, g: float, *,
    v0: ArrayLike = 0.0, p0: ArrayLike = 0.0,
) -> NavigationSolution:
    """Rotate into NED, remove gravity, integrate twice (the seed's chain).

    Parameters
    ----------
    time : array_like, shape (N,)
    accel : array_like, shape (N, 3)
        Calibrated specific force, platform frame, m/s².
    attitude : array_like, shape (N, 3, 3) or (3, 3)
        Orientation matrices ``C`` (use :func:`orientation_matrix` for
        quaternions or angles).
    g : float
        Local gravity, m/s².
    v0, p0 : array_like of 3 or float
        Initial velocity and position, NED.

    Returns
    -------
    NavigationSolution
    """
    f = to_ned(accel, attitude)
    a = remove_gravity(f, g)
    v, p = integrate_trapezoid(time, a, v0, p0)
    return NavigationSolution(np.asarray(time, dtype=float), f, a, v, p)


def noise_drift_sigma(
    sigma_a: float, dt: float, t: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """1σ drift of each velocity and position component from white noise alone.

    White noise of standard deviation ``σ_a`` per sample, integrated with
    step ``Δt``: ``σ_v(t) = σ_a·√(t·Δt)`` (velocity random walk) and
    ``σ_p(t) = σ_a·√(Δt)·t^{3/2}/√3``.

    Parameters
    ----------
    sigma_a : float
        Per-sample noise of one component, m/s².
    dt : float
        Sample step, s.
    t : array_like
        Times since the start of integration, s.

    Returns
    -------
    sigma_v, sigma_p : ndarray
    """
    t = np.asarray(t, dtype=float)
    return sigma_a * np.sqrt(t * dt), sigma_a * np.sqrt(dt) * t**1.5 / math.sqrt(3.0)

