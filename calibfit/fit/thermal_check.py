"""The thermal-model check: scatter about the polynomials, and heating against cooling.

Two questions about a fitted thermal model:

1. **Does each polynomial fit its points?** :func:`poly_check` is the χ²
   test of one coefficient's polynomial about its stage-1 values (or of a
   soak axis about its groups), against their variances. With
   ``extra_scatter`` 'auto' a rejection (p below ``chi2_p_warn``) switches on
   the coefficient's extra scatter ``s`` (sampled by MCMC, or estimated by
   REML for the Laplace path), so its uncertainty is inflated by what the
   points really scatter; 'on' always, 'off' never.
2. **Do the heating and cooling branches differ?** :func:`hysteresis_test`
   labels every window by the direction the temperature moved around it
   (:func:`branches`: later and earlier windows of the same recording) and
   fits, on top of the model, a bias offset of ``+h/2`` on heating windows and
   ``−h/2`` on cooling ones: its χ²(3) against the residual covariance (noise
   and extra scatter) tests ``h = 0``. A significant ``h`` names thermal
   hysteresis or a temperature lag (the sensor's temperature reading behind
   its die) in the warning, with ``|h|`` in mg.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import stats
from calibfit.fit.scatter import reml_tau2
from calibfit.windows.static import StaticWindow

__all__ = ["Hysteresis", "PolyCheck", "branches", "hysteresis_test", "poly_check"]

_F = NDArray[np.float64]


@dataclass(frozen=True)
class PolyCheck:
    """The χ² test of one polynomial about its points, and the extra-scatter decision.

    Attributes
    ----------
    chi2 : float
    dof : int
    p_value : float
        NaN without a degree of freedom.
    scatter : bool
        Whether the coefficient gets an extra scatter term.
    s2 : float
        Its REML estimate (0 when off), units of the points squared.
    """

    chi2: float
    dof: int
    p_value: float
    scatter: bool
    s2: float

    def to_dict(self) -> dict[str, object]:
        """JSON-ready row of ``fit.extra_scatter.stage2``."""
        return {"chi2_per_dof": self.chi2 / self.dof if self.dof > 0 else None,
                "p_value": None if math.isnan(self.p_value) else self.p_value,
                "on": self.scatter, "scatter": math.sqrt(self.s2)}


def poly_check(X: _F, y: _F, var: _F, *, mode: str, p_warn: float) -> PolyCheck:
    """χ² of the weighted polynomial fit ``y ≈ X·β`` and the extra-scatter decision.

    Parameters
    ----------
    X : ndarray, shape (G, k)
    y, var : ndarray, shape (G,)
    mode : {'auto', 'on', 'off'}
    p_warn : float
        'auto' switches the scatter on below this p-value.

    Returns
    -------
    PolyCheck
    """
    X, y, var = (np.asarray(a, float) for a in (X, y, var))
    G, k = X.shape
    w = 1.0 / var
    beta = np.linalg.lstsq(X * np.sqrt(w)[:, None], y * np.sqrt(w), rcond=None)[0]
    chi2 = float(np.sum((y - X @ beta) ** 2 * w))
    dof = G - k
    p = float(stats.chi2_sf(chi2, dof)) if dof > 0 else float("nan")
    # the sampler needs two degrees of freedom for the scatter (calibfit.fit.mcmc)
    on = dof >= 2 and (mode == "on" or (mode == "auto" and p < p_warn))
    s2 = 0.0
    if on:
        s2 = reml_tau2((y - X @ beta)[:, None], X[:, None, :], var[:, None, None],
                       np.ones((G, 1, 1))).tau2
    return PolyCheck(chi2, dof, p, on, s2)


def branches(windows: Sequence[StaticWindow]) -> _F:
    """``+½`` for a window on a heating branch, ``−½`` cooling, 0 when neither can be told.

    The direction is that of the temperature from the previous to the next
    window of the same recording (in time); a change below 0.5 °C is neither.
    """
    out = np.zeros(len(windows))
    by_rec: dict[tuple[str, str], list[int]] = {}
    for i, w in enumerate(windows):
        by_rec.setdefault((w.source, w.recording), []).append(i)
    for idx in by_rec.values():
        idx = sorted(idx, key=lambda i: windows[i].t_start)
        t = np.array([windows[i].temperature_c for i in idx])
        if t.size < 2 or not np.all(np.isfinite(t)):
            continue
        nxt = np.concatenate([t[1:], t[-1:]])
        prv = np.concatenate([t[:1], t[:-1]])
        d = nxt - prv
        out[idx] = np.where(d > 0.5, 0.5, np.where(d < -0.5, -0.5, 0.0))
    return out


@dataclass(frozen=True)
class Hysteresis:
    """The heating-against-cooling test.

    Attributes
    ----------
    h : ndarray, shape (3,)
        Heating minus cooling bias offset, in the units of ``Zb``'s columns (raw).
    chi2 : float
        ``ĥᵀ·Cov(ĥ)⁻¹·ĥ``, χ²(3) when the branches agree.
    p_value : float
    n_heating, n_cooling : int
    """

    h: _F
    chi2: float
    p_value: float
    n_heating: int
    n_cooling: int


def hysteresis_test(e: _F, V: _F, J: _F, dpred_db: _F, b: _F) -> Hysteresis | None:
    """Whether a bias offset between the heating and cooling windows explains the residuals.

    Parameters
    ----------
    e : ndarray, shape (W, q)
        Residuals of the fitted model.
    V : ndarray, shape (W, q, q)
        Their covariance (noise and extra scatter).
    J : ndarray, shape (W, q, P)
        Jacobian of the prediction over the fitted parameters (refitted with ``h``).
    dpred_db : ndarray, shape (W, q, 3)
        Derivative of the prediction with respect to the bias ``B``.
    b : ndarray, shape (W,)
        :func:`branches`.

    Returns
    -------
    Hysteresis or None
        None unless at least three windows are on each branch.
    """
    n_h, n_c = int(np.sum(b > 0)), int(np.sum(b < 0))
    if n_h < 3 or n_c < 3:
        return None
    Z = np.concatenate([J, b[:, None, None] * dpred_db], axis=2)
    Vi = np.linalg.inv(V)
    A = np.einsum("wip,wij,wjq->pq", Z, Vi, Z)
    rhs = np.einsum("wip,wij,wj->p", Z, Vi, e)
    d = np.sqrt(np.diag(A))
    d[d == 0] = 1.0
    try:
        cov = np.linalg.inv(A / np.outer(d, d)) / np.outer(d, d)
    except np.linalg.LinAlgError:
        return None
    theta = cov @ rhs
    h, ch = theta[-3:], cov[-3:, -3:]
    try:
        chi2 = float(h @ np.linalg.solve(ch, h))
    except np.linalg.LinAlgError:
        return None
    return Hysteresis(h, chi2, float(stats.chi2_sf(chi2, 3)), n_h, n_c)
