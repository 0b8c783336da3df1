"""Fisher information of the 48 thermal terms (the Cramér–Rao bound of the joint fit).

The Jacobian of each window's mean (known orientation) or norm (unknown)
with respect to the 12 coefficient values at the window's temperature, from
the independent numpy Jacobians of :mod:`calibfit.fit.fisher`, times the powers
of ``ΔT``, weighted by the window-mean covariance.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.fit.fisher import jacobian_known, jacobian_norm
from calibfit.windows.static import StaticWindow

__all__ = ["thermal_fisher"]

_NT = len(model.COEFF_NAMES) * model.N_TERMS


def _powers(dt: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.vander(np.asarray(dt, float), model.N_TERMS, increasing=True)


def thermal_fisher(
    terms: NDArray[np.float64], windows: Sequence[StaticWindow], *, known: bool
) -> NDArray[np.float64]:
    """Fisher information of the window means about the 48 thermal terms.

    The Jacobian of each window's mean (known orientation) or norm (unknown)
    with respect to the 12 coefficient values at the window's temperature,
    times the powers of ΔT, weighted by the window-mean covariance.

    Parameters
    ----------
    terms : ndarray, shape (12, 4)
        Where to evaluate (the truth, for a Cramér–Rao bound).
    windows : sequence of StaticWindow
    known : bool

    Returns
    -------
    ndarray, shape (48, 48)
        Over :data:`calibfit.core.model.TERM_NAMES`; rows and columns of the gauge
        terms are zero when ``known`` is False.
    """
    F = np.zeros((_NT, _NT))
    for w in windows:
        vals = model.coefficients_at(terms, w.temperature_c)
        p = _powers(np.array([w.temperature_c - model.REFERENCE_TEMPERATURE_C]))[0]
        if known:
            _, J = jacobian_known(vals, (w.g_local * w.reference)[None, :])
            J48 = np.einsum("ic,k->ick", J[0], p).reshape(3, _NT)
            F += J48.T @ np.linalg.solve(w.cov_mean, J48)
        else:
            _, J, dv = jacobian_norm(vals, w.mean[None, :], w.b_d)
            var = float(dv[0] @ w.cov_mean @ dv[0])
            J48 = np.einsum("c,k->ck", J[0], p).reshape(1, _NT)
            F += J48.T @ J48 / var
    if not known:
        for name in model.GAUGE_FIXED:
            i = model.COEFF_NAMES.index(name) * model.N_TERMS
            F[i : i + 4, :] = 0.0
            F[:, i : i + 4] = 0.0
    return F
