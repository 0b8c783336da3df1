"""Known motion for the navigation check: a still soak and a smooth trajectory.

Attitude follows the seed page: ``C`` takes North-East-Down vectors into the
platform frame, so the specific force is ``A = C·(a_NED − g_NED)`` with
``g_NED = [0, 0, +g]``, and ``f_NED = Cᵀ·A``. ``C = C_nbᵀ`` with the 3-2-1
(yaw ψ, pitch θ, roll φ) body-to-NED matrix ``C_nb = Rz(ψ)·Ry(θ)·Rx(φ)``.

Every moving quantity of the trajectory uses the bump shape
``b(t) = (1 − cos ωt)²/4`` over the moving interval (``ω = 2πk/T``), whose
value, rate and acceleration are zero at both ends, so the trajectory starts
and ends at rest and the derivatives are exact.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["Kinematics", "dcm_ned_to_platform", "static_kinematics", "trajectory_kinematics"]


@dataclass(frozen=True)
class Kinematics:
    """True motion sampled on the time grid.

    Attributes
    ----------
    time : ndarray, shape (N,)
    attitude : ndarray, shape (N, 3, 3)
        ``C`` (NED → platform).
    position, velocity : ndarray, shape (N, 3)
        NED, m and m/s.
    specific_force : ndarray, shape (N, 3)
        Platform frame, m/s².
    """

    time: NDArray[np.float64]
    attitude: NDArray[np.float64]
    position: NDArray[np.float64]
    velocity: NDArray[np.float64]
    specific_force: NDArray[np.float64]


def dcm_ned_to_platform(yaw: ArrayLike, pitch: ArrayLike, roll: ArrayLike) -> NDArray[np.float64]:
    """``C = (Rz(ψ)·Ry(θ)·Rx(φ))ᵀ`` for angles in radians (broadcast).

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    y, p, r = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (yaw, pitch, roll)))
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    cnb = np.empty((*y.shape, 3, 3))
    cnb[..., 0, 0] = cy * cp
    cnb[..., 0, 1] = cy * sp * sr - sy * cr
    cnb[..., 0, 2] = cy * sp * cr + sy * sr
    cnb[..., 1, 0] = sy * cp
    cnb[..., 1, 1] = sy * sp * sr + cy * cr
    cnb[..., 1, 2] = sy * sp * cr - cy * sr
    cnb[..., 2, 0] = -sp
    cnb[..., 2, 1] = cp * sr
    cnb[..., 2, 2] = cp * cr
    return np.swapaxes(cnb, -1, -2)


def _gravity_reaction(C: NDArray[np.float64], a_ned: NDArray[np.float64], g: float
                      ) -> NDArray[np.float64]:
    f_ned = a_ned - np.array([0.0, 0.0, g])
    return np.einsum("nij,nj->ni", C, f_ned)


def static_kinematics(
    n: int, rate_hz: float, g: float, yaw: float, pitch: float, roll: float
) -> Kinematics:
    """A sensor held still at one attitude (angles in radians).

    Returns
    -------
    Kinematics
    """
    t = np.arange(n) / rate_hz
    C = np.broadcast_to(dcm_ned_to_platform(yaw, pitch, roll), (n, 3, 3)).copy()
    z = np.zeros((n, 3))
    return Kinematics(t, C, z, z.copy(), _gravity_reaction(C, z, g))


def _bump(t: NDArray[np.float64], T: float, k: int) -> tuple[NDArray[np.float64], ...]:
    """``(1 − cos ωt)²/4`` and its first two derivatives, zero outside [0, T]."""
    w = 2 * np.pi * k / T
    inside = (t >= 0) & (t <= T)
    c, s = np.cos(w * t), np.sin(w * t)
    b = np.where(inside, (1 - c) ** 2 / 4, 0.0)
    db = np.where(inside, (1 - c) * s * w / 2, 0.0)
    ddb = np.where(inside, (s * s + c - c * c) * w * w / 2, 0.0)
    return b, db, ddb


def trajectory_kinematics(
    n: int,
    rate_hz: float,
    g: float,
    rng: np.random.Generator,
    *,
    static_s: float = 5.0,
    amplitude_m: float = 5.0,
    attitude_deg: float = 20.0,
) -> Kinematics:
    """A smooth known trajectory between two still periods of ``static_s`` seconds.

    Position: per NED axis a bump of random amplitude (north/east up to
    ``amplitude_m``, down a tenth of it) and harmonic k ∈ {1, 2}. Attitude:
    a random initial heading, yaw swinging by up to 4·``attitude_deg`` and
    pitch/roll by up to ``attitude_deg``.

    Returns
    -------
    Kinematics
    """
    t = np.arange(n) / rate_hz
    T = t[-1] - 2 * static_s
    if T <= 1.0:
        raise ValueError("trajectory: duration must exceed 2·static_s by at least 1 s")
    tm = t - static_s
    amp = rng.uniform(0.5, 1.0, 3) * amplitude_m * np.array([1.0, 1.0, 0.1])
    amp *= np.where(rng.random(3) < 0.5, -1.0, 1.0)
    harm = rng.integers(1, 3, 3)
    pos, vel, acc = np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 3))
    for i in range(3):
        b, db, ddb = _bump(tm, T, int(harm[i]))
        pos[:, i], vel[:, i], acc[:, i] = amp[i] * b, amp[i] * db, amp[i] * ddb
    ang_amp = np.deg2rad(attitude_deg) * rng.uniform(0.5, 1.0, 3) * np.array([4.0, 1.0, 1.0])
    ang_amp *= np.where(rng.random(3) < 0.5, -1.0, 1.0)
    ang_harm = rng.integers(1, 4, 3)
    yaw0 = rng.uniform(-np.pi, np.pi)
    ang = [ang_amp[i] * _bump(tm, T, int(ang_harm[i]))[0] for i in range(3)]
    C = dcm_ned_to_platform(yaw0 + ang[0], ang[1], ang[2])
    return Kinematics(t, C, pos, vel, _gravity_reaction(C, acc, g))
