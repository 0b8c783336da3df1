"""Polynomials in ΔT = T − 25 °C: the order rules, BIC selection and the bands of C(T).

Order: a cubic needs 4 temperature groups. With fewer, ``order='auto'`` fits
the highest order the groups support (groups − 1) and warns; an explicit
order above that is an :class:`~calibfit.core.errors.IdentifiabilityError`.
``'auto-bic'`` picks each coefficient's order by the Bayesian information
criterion.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core.errors import FitQualityWarning, IdentifiabilityError
from calibfit.fit.mcmc import wls
from calibfit.windows.static import StaticWindow

__all__ = ["band", "bic_order", "laplace_draws", "location", "powers", "resolve_order"]

#: The 2.5 %, 50 % and 97.5 % quantiles of the standard normal distribution.
_Z95 = np.array([-1.959964, 0.0, 1.959964])


def location(windows: Sequence[StaticWindow]) -> dict[str, str | None]:
    """``file`` and ``recording`` of the first window, for an error's keyword arguments."""
    w = windows[0]
    return {"file": w.source or None, "recording": w.recording}


def powers(dt: NDArray[np.float64], order: int) -> NDArray[np.float64]:
    """Design matrix ``[1, ΔT, …, ΔT^order]``, shape (len(dt), order + 1)."""
    return np.vander(np.asarray(dt, float), order + 1, increasing=True)


def resolve_order(order: str | int, n_groups: int, windows: Sequence[StaticWindow],
                  notes: list[str]) -> int | str:
    """The polynomial order to fit (or 'auto-bic'), by the order rules.

    A fall-back below a cubic is warned about (as the caller's caller: the
    thermal fit's user) and appended to ``notes``.

    Raises
    ------
    IdentifiabilityError
        An explicit order above ``n_groups − 1``.
    """
    top = min(3, n_groups - 1)
    if str(order) in ("auto", "auto-bic"):
        if top < 3:
            msg = (f"only {n_groups} temperature groups: a cubic needs 4; fitting order {top} "
                   "(C{k} above it are 0) — add temperatures for a full cubic")
            warnings.warn(msg, FitQualityWarning, stacklevel=3)
            notes.append(msg)
        return top if str(order) == "auto" else "auto-bic"
    k = int(order)
    if k > top:
        raise IdentifiabilityError(
            f"order {k} asked but the static windows form only {n_groups} temperature "
            f"group(s); order {k} needs at least {k + 1} (use --order auto)",
            field="temperature", **location(windows),
        )
    return k


def bic_order(dt: NDArray[np.float64], y: NDArray[np.float64], var: NDArray[np.float64],
              top: int) -> int:
    """The order (0…``top``) of the lowest BIC of a weighted polynomial fit."""
    best, best_k = np.inf, 0
    for k in range(top + 1):
        X = powers(dt, k)
        beta, _ = wls(X, y, var)
        bic = float(np.sum((y - X @ beta) ** 2 / var)) + (k + 1) * np.log(len(y))
        if bic < best - 1e-12:
            best, best_k = bic, k
    return best_k


def laplace_draws(pg: NDArray[np.float64], terms: NDArray[np.float64],
                  cov: NDArray[np.float64]) -> NDArray[np.float64]:
    """The Gaussian band of one C(T): its 2.5 %, 50 % and 97.5 % rows at the grid.

    Parameters
    ----------
    pg : ndarray, shape (T, 4)
        :func:`powers` of the grid, order 3.
    terms : ndarray, shape (4,)
    cov : ndarray, shape (4, 4)
        Covariance of the terms.
    """
    sd = np.sqrt(np.clip(np.einsum("ti,ij,tj->t", pg, cov, pg), 0, None))
    return (pg @ terms)[None, :] + _Z95[:, None] * sd


def band(grid: NDArray[np.float64], draws: Mapping[str, NDArray[np.float64]]) -> dict[str, Any]:
    """JSON-ready band of every C(T): median, 2.5 % and 97.5 % of the draws at each grid point."""
    out: dict[str, Any] = {"temperature_c": grid.tolist()}
    for name, c in draws.items():
        lo, med, hi = np.quantile(c, [0.025, 0.5, 0.975], axis=0)
        out[name] = {"q025": lo.tolist(), "median": med.tolist(), "q975": hi.tolist()}
    return out
