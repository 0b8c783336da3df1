"""The tumble solvers behind one call: known orientation (GLS) or unknown (field-magnitude ML).

Like :func:`scipy.optimize.least_squares`, which hands its problem to one
algorithm module per method, :func:`solve` takes a checked
:class:`~calibfit.fit.design.Design` and hands it to
:func:`~calibfit.fit.solve_known.solve_known` or
:func:`~calibfit.fit.solve_unknown.solve_unknown`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.fit.design import Design
from calibfit.fit.solve_known import solve_known
from calibfit.fit.solve_unknown import ellipsoid_start, solve_unknown

__all__ = ["Solution", "solve"]


@dataclass(frozen=True)
class Solution:
    """A solved tumble design.

    Attributes
    ----------
    design : Design
    values : ndarray, shape (12,)
        Coefficient values in :data:`calibfit.core.model.COEFF_NAMES` order.
    drift : ndarray, shape (design.drift.n,)
        Bias-drift rates, raw units per second.
    converged : bool
        Always True for the linear known-orientation fit.
    """

    design: Design
    values: NDArray[np.float64]
    drift: NDArray[np.float64]
    converged: bool


def solve(design: Design, x0: NDArray[np.float64] | None = None,
          d0: NDArray[np.float64] | None = None) -> Solution:
    """Fit the coefficients (and drift terms) of ``design``.

    Parameters
    ----------
    design : Design
        Checked (:meth:`Design.check`).
    x0, d0 : ndarray, optional
        Start of the unknown-orientation fit (default: the ellipsoid fit, no drift).

    Returns
    -------
    Solution
    """
    if design.known:
        values, drift = solve_known(design)
        return Solution(design, values, drift, True)
    start = ellipsoid_start(design) if x0 is None else x0
    values, drift, converged = solve_unknown(design, start, d0)
    return Solution(design, values, drift, converged)
