"""The Earth's rate as each static window of a tumble sees it.

In North-East-Down the Earth turns at ``Ω·(cos φ, 0, −sin φ)``: ``Ω·sin φ``
along the local vertical and ``Ω·cos φ`` towards north. Gravity's direction
``u_w`` in each window gives the vertical part exactly. The horizontal part
needs north in the body, which a tumble does not measure; but the motions'
rotations chain the windows together, so one heading ``ψ`` of the first
window fixes north in all of them (a gyrocompass over the whole tumble).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from calibfit.fit import gyro_model as gm

__all__ = ["EARTH_RATE", "earth_in_windows", "fit_heading", "with_earth"]

#: The Earth's rotation rate (WGS 84), rad/s.
EARTH_RATE = 7.292115e-5


def _normal_basis(u: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    a = np.eye(3)[int(np.argmin(np.abs(u)))]
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(u, e1)


def earth_in_windows(u: NDArray[np.float64], latitude_rad: float,
                     chain: Sequence[NDArray[np.float64]] | None = None,
                     pairs: Sequence[tuple[int, int]] | None = None,
                     heading_rad: float | None = None) -> NDArray[np.float64]:
    """The Earth's rate in the body frame of every window, rad/s.

    Parameters
    ----------
    u : ndarray, shape (W, 3)
        Gravity's 'up' direction in each window.
    latitude_rad : float
    chain : sequence of ndarray (3, 3), optional
        The rotation of each motion (body at window ``i`` to body at ``j``).
    pairs : sequence of (int, int), optional
        The windows ``(i, j)`` of each motion in ``chain``.
    heading_rad : float, optional
        Heading of window 0 (north's angle in the plane normal to ``u_0``).
        Without it (or without the chain) only the vertical part is returned;
        windows the chain does not reach get only the vertical part too.

    Returns
    -------
    ndarray, shape (W, 3)
    """
    u = np.asarray(u, dtype=float)
    out = EARTH_RATE * np.sin(latitude_rad) * u
    if heading_rad is None or chain is None or pairs is None:
        return out
    step = {i: R for (i, j), R in zip(pairs, chain, strict=True) if j == i + 1}
    e1, e2 = _normal_basis(u[0])
    north = np.cos(heading_rad) * e1 + np.sin(heading_rad) * e2
    R0 = np.eye(3)
    for w in range(len(u)):
        if w > 0:
            if w - 1 not in step:
                break
            R0 = R0 @ step[w - 1]
        n = R0.T @ north
        n = n - (n @ u[w]) * u[w]
        out[w] += EARTH_RATE * np.cos(latitude_rad) * n / np.linalg.norm(n)
    return out


def with_earth(prob: gm.GyroProblem, lat: float, p: NDArray[np.float64] | None,
               heading: float | None = None) -> gm.GyroProblem:
    """``prob`` with the Earth's rate of every window (vertical only without ``p`` and heading)."""
    chain = None if p is None else [gm.motion_rotation(p, m, prob.earth) for m in prob.motions]
    pairs = None if p is None else [(m.i, m.j) for m in prob.motions]
    return replace(prob, earth=earth_in_windows(prob.dirs.u, lat, chain, pairs, heading))


def fit_heading(prob: gm.GyroProblem, lat: float, p: NDArray[np.float64]) -> float | None:
    """Heading of window 0 that best explains the static means (grid over 360° in 5° steps).

    With ``K`` fixed, each heading gives the Earth's rate in every window; the
    static means, corrected by it, should agree on one bias: the heading
    whose scatter (in units of the window noise) is least is returned. For a
    gyroscope that does not resolve the horizontal Earth rate every heading
    fits alike and the choice does not matter.
    """
    K, _ = gm.split(p)
    chain = [gm.motion_rotation(p, m, prob.earth) for m in prob.motions]
    pairs = [(m.i, m.j) for m in prob.motions]
    best, best_cost = None, np.inf
    for psi in np.radians(np.arange(0.0, 360.0, 5.0)):
        e = earth_in_windows(prob.dirs.u, lat, chain, pairs, psi)
        x = prob.static_mean + np.linalg.solve(K, e.T).T
        cost = float(np.sum((x - x.mean(axis=0)) ** 2 / np.diagonal(prob.static_cov, axis1=1,
                                                                     axis2=2)))
        if cost < best_cost:
            best, best_cost = float(psi), cost
    return best
