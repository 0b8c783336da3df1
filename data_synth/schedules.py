"""Tumble schedules (pose directions) and the small rotations used to perturb them.

A schedule is a (P, 3) array of unit vectors: the direction of the specific
force (gravity's reaction, "up") of each pose in the platform frame, which is
what a contract ``reference`` row holds.
"""

from __future__ import annotations

import itertools

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["SCHEDULES", "pose_table", "rotate", "rotation_to", "schedule", "tilt"]

#: Names accepted by :func:`schedule`.
SCHEDULES = ("faces6", "faces18", "faces26", "random")


def _unit(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _faces() -> NDArray[np.float64]:
    return np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], float)


def _edges() -> NDArray[np.float64]:
    out = []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        for si, sj in itertools.product((1, -1), repeat=2):
            v = np.zeros(3)
            v[i], v[j] = si, sj
            out.append(v)
    return _unit(np.array(out))


def _corners() -> NDArray[np.float64]:
    return _unit(np.array(list(itertools.product((1, -1), repeat=3)), dtype=float))


def rotate(v: ArrayLike, rotvec: ArrayLike) -> NDArray[np.float64]:
    """Rotate vectors by rotation vectors (Rodrigues' formula).

    Parameters
    ----------
    v : array_like, shape (..., 3)
    rotvec : array_like, shape (..., 3)
        Axis times angle in radians; broadcast against ``v``.

    Returns
    -------
    ndarray, shape (..., 3)
    """
    v = np.asarray(v, dtype=float)
    w = np.asarray(rotvec, dtype=float)
    theta = np.linalg.norm(w, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        k = np.where(theta > 0, w / np.where(theta > 0, theta, 1.0), 0.0)
    c, s = np.cos(theta), np.sin(theta)
    kv = np.sum(k * v, axis=-1, keepdims=True)
    return v * c + np.cross(k, v) * s + k * kv * (1.0 - c)


def rotation_to(a: ArrayLike, b: ArrayLike) -> tuple[NDArray[np.float64], float]:
    """The shortest rotation taking unit vector ``a`` onto ``b``.

    Parameters
    ----------
    a, b : array_like, shape (3,)

    Returns
    -------
    axis : ndarray, shape (3,)
        Unit axis (any perpendicular axis when ``b = −a``).
    angle : float
        Radians, in [0, π].
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float)
    cross = np.cross(a, b)
    sin = float(np.linalg.norm(cross))
    cos = float(np.dot(a, b))
    angle = float(np.arctan2(sin, cos))
    if sin > 1e-12:
        return cross / sin, angle
    # parallel or antiparallel: any axis perpendicular to a
    trial = np.eye(3)[int(np.argmin(np.abs(a)))]
    axis = np.cross(a, trial)
    return axis / np.linalg.norm(axis), angle


def tilt(v: ArrayLike, rms_deg: float, rng: np.random.Generator) -> NDArray[np.float64]:
    """Tilt each direction by a random small rotation of RMS tilt ``rms_deg``.

    The rotation vector is isotropic Gaussian with per-axis standard deviation
    ``rms_deg/√2``, so the tilt of a direction (the part of the rotation
    perpendicular to it) has RMS ``rms_deg``.

    Parameters
    ----------
    v : array_like, shape (P, 3)
    rms_deg : float
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (P, 3)
        Unit vectors.
    """
    v = np.atleast_2d(np.asarray(v, dtype=float))
    w = rng.normal(0.0, np.deg2rad(rms_deg) / np.sqrt(2.0), v.shape)
    return _unit(rotate(v, w))


def schedule(name: str, n: int | None = None, rng: np.random.Generator | None = None) -> NDArray[
    np.float64
]:
    """Pose directions of a tumble.

    Parameters
    ----------
    name : {'faces6', 'faces18', 'faces26', 'random'}
        ``faces6``: ±x, ±y, ±z. ``faces18``: the faces and the 12 edges
        (45° between two axes). ``faces26``: faces, edges and the 8 corners.
        ``random``: ``n`` directions spread evenly over the sphere (a
        Fibonacci lattice turned by a random rotation drawn from ``rng``;
        unturned without ``rng``).
    n : int, optional
        Number of directions of ``random`` (at least 4); must be None or
        match for the named schedules.
    rng : numpy.random.Generator, optional

    Returns
    -------
    ndarray, shape (P, 3)
        Unit vectors, the specific force direction of each pose in the
        platform frame (a contract ``reference``).
    """
    if name == "faces6":
        out = _faces()
    elif name == "faces18":
        out = np.vstack([_faces(), _edges()])
    elif name == "faces26":
        out = np.vstack([_faces(), _edges(), _corners()])
    elif name == "random":
        if n is None or int(n) < 4:
            raise ValueError(f"schedule 'random' needs n ≥ 4 directions, got {n}")
        n = int(n)
        i = np.arange(n) + 0.5
        z = 1.0 - 2.0 * i / n
        phi = np.pi * (1.0 + np.sqrt(5.0)) * i
        r = np.sqrt(1.0 - z * z)
        out = np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
        if rng is not None:
            q = rng.normal(size=4)
            q /= np.linalg.norm(q)
            w = 2.0 * np.arccos(np.clip(q[0], -1, 1)) * _unit(q[1:] + 1e-300)
            out = rotate(out, w)
        return _unit(out)
    else:
        raise ValueError(f"unknown schedule {name!r}; choose one of {', '.join(SCHEDULES)}")
    if n is not None and int(n) != out.shape[0]:
        raise ValueError(f"schedule {name!r} has {out.shape[0]} poses, not {n}")
    return out


def pose_table(given: ArrayLike) -> NDArray[np.float64]:
    """A given pose table (option ``directions``), checked: (P, 3) unit vectors.

    Raises
    ------
    ValueError
        Not a list of ``[x, y, z]``, or a row that is not a unit vector (within 1e-3).
    """
    d = np.asarray(given, dtype=float)
    if d.ndim != 2 or d.shape[1] != 3 or d.shape[0] < 1 or not np.all(np.isfinite(d)):
        raise ValueError(f"directions must be a list of [x, y, z], got shape {d.shape}")
    norm = np.linalg.norm(d, axis=1)
    if np.any(np.abs(norm - 1.0) > 1e-3):
        raise ValueError("directions must be unit vectors (|u| within 1e-3 of 1)")
    return d / norm[:, None]
