"""Orientation of the platform: matrices, quaternions, yaw-pitch-roll and levelling.

Conventions (those of :mod:`calibfit.checks.navigation`): ``C`` takes
North-East-Down vectors into the platform frame; yaw ψ, pitch θ, roll φ are
the aerospace 3-2-1 sequence, ``C = Rx(φ)·Ry(θ)·Rz(ψ)`` (frame rotations);
quaternions are scalar first ``[w, x, y, z]``, Hamilton, rotating platform
vectors into NED, so ``C = R(q)ᵀ``.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "attitude_from_specific_force",
    "dcm_from_quaternion",
    "dcm_from_ypr",
    "orientation_matrix",
    "quaternion_from_dcm",
    "ypr_from_dcm",
]


def dcm_from_ypr(
    yaw: ArrayLike, pitch: ArrayLike, roll: ArrayLike, *, degrees: bool = False
) -> NDArray[np.float64]:
    """Orientation matrix ``C`` (NED → platform) of 3-2-1 yaw, pitch, roll.

    Parameters
    ----------
    yaw, pitch, roll : array_like
        Broadcast against each other.
    degrees : bool
        Angles in degrees instead of radians.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    y, p, r = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (yaw, pitch, roll)))
    if degrees:
        y, p, r = np.deg2rad(y), np.deg2rad(p), np.deg2rad(r)
    cy, sy, cp, sp, cr, sr = np.cos(y), np.sin(y), np.cos(p), np.sin(p), np.cos(r), np.sin(r)
    C = np.empty((*y.shape, 3, 3))
    C[..., 0, 0] = cp * cy
    C[..., 0, 1] = cp * sy
    C[..., 0, 2] = -sp
    C[..., 1, 0] = sr * sp * cy - cr * sy
    C[..., 1, 1] = sr * sp * sy + cr * cy
    C[..., 1, 2] = sr * cp
    C[..., 2, 0] = cr * sp * cy + sr * sy
    C[..., 2, 1] = cr * sp * sy - sr * cy
    C[..., 2, 2] = cr * cp
    return C


def ypr_from_dcm(C: ArrayLike, *, degrees: bool = False) -> NDArray[np.float64]:
    """Yaw, pitch, roll of an orientation matrix (inverse of :func:`dcm_from_ypr`).

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)
    degrees : bool

    Returns
    -------
    ndarray, shape (..., 3)
        ``[yaw, pitch, roll]``; pitch in [−90°, 90°].
    """
    C = np.asarray(C, dtype=float)
    yaw = np.arctan2(C[..., 0, 1], C[..., 0, 0])
    pitch = -np.arcsin(np.clip(C[..., 0, 2], -1.0, 1.0))
    roll = np.arctan2(C[..., 1, 2], C[..., 2, 2])
    out = np.stack([yaw, pitch, roll], axis=-1)
    return np.rad2deg(out) if degrees else out


def dcm_from_quaternion(q: ArrayLike) -> NDArray[np.float64]:
    """Orientation matrix ``C`` (NED → platform) of a body-to-NED quaternion.

    Parameters
    ----------
    q : array_like, shape (..., 4)
        Scalar first ``[w, x, y, z]``, Hamilton, rotating platform vectors
        into NED; normalised here (must not be zero).

    Returns
    -------
    ndarray, shape (..., 3, 3)
        ``C = R(q)ᵀ``.
    """
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 4:
        raise ValueError(f"quaternions must have 4 components, got shape {q.shape}")
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(norm == 0) or not np.all(np.isfinite(norm)):
        raise ValueError("quaternions must be finite and non-zero")
    w, x, y, z = np.moveaxis(q / norm, -1, 0)
    R = np.empty((*w.shape, 3, 3))
    R[..., 0, 0] = 1 - 2 * (y * y + z * z)
    R[..., 0, 1] = 2 * (x * y - w * z)
    R[..., 0, 2] = 2 * (x * z + w * y)
    R[..., 1, 0] = 2 * (x * y + w * z)
    R[..., 1, 1] = 1 - 2 * (x * x + z * z)
    R[..., 1, 2] = 2 * (y * z - w * x)
    R[..., 2, 0] = 2 * (x * z - w * y)
    R[..., 2, 1] = 2 * (y * z + w * x)
    R[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return np.swapaxes(R, -1, -2)


def quaternion_from_dcm(C: ArrayLike) -> NDArray[np.float64]:
    """Body-to-NED quaternion ``[w, x, y, z]`` (w ≥ 0) of an orientation matrix.

    Parameters
    ----------
    C : array_like, shape (..., 3, 3)

    Returns
    -------
    ndarray, shape (..., 4)
    """
    R = np.swapaxes(np.asarray(C, dtype=float), -1, -2)
    m = R.reshape(-1, 3, 3)
    out = np.empty((m.shape[0], 4))
    for k, r in enumerate(m):  # Shepperd's method, the largest pivot
        tr = np.trace(r)
        i = int(np.argmax([tr, r[0, 0], r[1, 1], r[2, 2]]))
        if i == 0:
            s = 2 * math.sqrt(1 + tr)
            q = [s / 4, (r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s]
        elif i == 1:
            s = 2 * math.sqrt(1 + r[0, 0] - r[1, 1] - r[2, 2])
            q = [(r[2, 1] - r[1, 2]) / s, s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s]
        elif i == 2:
            s = 2 * math.sqrt(1 + r[1, 1] - r[0, 0] - r[2, 2])
            q = [(r[0, 2] - r[2, 0]) / s, (r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s]
        else:
            s = 2 * math.sqrt(1 + r[2, 2] - r[0, 0] - r[1, 1])
            q = [(r[1, 0] - r[0, 1]) / s, (r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4]
        out[k] = np.sign(q[0] or 1.0) * np.asarray(q)
    return out.reshape(*R.shape[:-2], 4)


def orientation_matrix(
    attitude: ArrayLike, kind: Literal["dcm", "quaternion", "ypr"] = "dcm", *,
    degrees: bool = False,
) -> NDArray[np.float64]:
    """Orientation matrices ``C`` from any of the three representations.

    Parameters
    ----------
    attitude : array_like
        ``(..., 3, 3)`` for ``'dcm'``, ``(..., 4)`` for ``'quaternion'``,
        ``(..., 3)`` ``[yaw, pitch, roll]`` for ``'ypr'``.
    kind : {'dcm', 'quaternion', 'ypr'}
    degrees : bool
        For ``'ypr'``: angles in degrees.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    a = np.asarray(attitude, dtype=float)
    if kind == "dcm":
        if a.shape[-2:] != (3, 3):
            raise ValueError(f"a DCM must have shape (..., 3, 3), got {a.shape}")
        return a
    if kind == "quaternion":
        return dcm_from_quaternion(a)
    if kind == "ypr":
        if a.shape[-1] != 3:
            raise ValueError(f"yaw-pitch-roll must have shape (..., 3), got {a.shape}")
        return dcm_from_ypr(a[..., 0], a[..., 1], a[..., 2], degrees=degrees)
    raise ValueError(f"kind must be 'dcm', 'quaternion' or 'ypr', got {kind!r}")


def attitude_from_specific_force(f: ArrayLike) -> NDArray[np.float64]:
    """Levelling: the orientation whose gravity reaction points along ``f``, yaw 0.

    At rest ``A = C·[0, 0, −g] = g·[sin θ, −sin φ·cos θ, −cos φ·cos θ]``, so
    ``θ = atan2(A_x, √(A_y² + A_z²))`` and ``φ = atan2(−A_y, −A_z)``. Yaw is
    unobservable from gravity and set to 0.

    Parameters
    ----------
    f : array_like, shape (..., 3)
        Mean specific force at rest, platform frame.

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    f = np.asarray(f, dtype=float)
    pitch = np.arctan2(f[..., 0], np.hypot(f[..., 1], f[..., 2]))
    roll = np.arctan2(-f[..., 1], -f[..., 2])
    return dcm_from_ypr(np.zeros_like(pitch), pitch, roll)
