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

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from calibfit.core import stats
from calibfit.fit.scatter import reml_tau2
from calibfit.windows.static import StaticWindow

__all__ = ["Hysteresis", "PolyCheck", "branch_runs", "branches", "hysteresis_test",
           "poly_check", "window_scatter"]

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


def window_scatter(windows: Sequence[StaticWindow], order: int, *, mode: str,
                   p_warn: float) -> _F:
    """Per raw axis, the extra scatter ``s²`` of single windows about a polynomial in ΔT.

    The soak of a bias-only fit is grouped by temperature before its
    polynomials are fitted; windows of one group that disagree (a heating
    and a cooling visit of the same temperature) would vanish into the
    group's mean. This is the :func:`poly_check` of every axis on the windows
    themselves, so their scatter enters each group's variance.

    Returns
    -------
    ndarray, shape (3,)
        ``s²`` per axis, raw units² (0 where the check does not switch it on).
    """
    dt = np.array([w.temperature_c for w in windows]) - 25.0
    X = np.vander(dt, order + 1, increasing=True)
    y = np.array([w.mean for w in windows])
    var = np.array([np.diag(w.cov_mean) for w in windows])
    return np.array([poly_check(X, y[:, j], var[:, j], mode=mode, p_warn=p_warn).s2
                     for j in range(3)])


def branches(windows: Sequence[StaticWindow], width_c: float = 1.0) -> _F:
    """``+½`` for a window on a heating branch, ``−½`` cooling, 0 before the first turn is seen.

    A play operator on the window temperatures in time order: the branch is
    heating once the temperature has risen ``width_c`` above its last minimum,
    cooling once it has fallen that far below its last maximum. Windows are
    ordered by time over a whole file when its recordings follow each other
    (plateaus recorded one after another), else within each recording.
    """
    return branch_runs(windows, width_c)[0]


def branch_runs(windows: Sequence[StaticWindow], width_c: float = 1.0
                ) -> tuple[_F, list[NDArray[np.int64]]]:
    """:func:`branches`, and per time-ordered chain the windows before its first turn.

    Returns
    -------
    labels : ndarray, shape (W,)
        As :func:`branches`.
    unknown : list of ndarray of int
        For each chain (a file whose recordings follow each other, else one
        recording) the indices, in time order, of its windows with a finite
        temperature and label 0: the branch the temperatures cannot tell.
    """
    out = np.zeros(len(windows))
    unknown: list[NDArray[np.int64]] = []
    by_src: dict[str, list[int]] = {}
    for i, w in enumerate(windows):
        by_src.setdefault(w.source, []).append(i)
    for idx in by_src.values():
        spans: dict[str, list[float]] = {}
        for i in idx:
            w = windows[i]
            lo_hi = spans.setdefault(w.recording, [w.t_start, w.t_stop])
            lo_hi[0], lo_hi[1] = min(lo_hi[0], w.t_start), max(lo_hi[1], w.t_stop)
        order = sorted(spans.values())
        follow = all(a[1] <= b[0] for a, b in itertools.pairwise(order))
        runs = [idx] if follow else [[i for i in idx if windows[i].recording == r] for r in spans]
        for run in runs:
            br, lo, hi = 0.0, math.inf, -math.inf
            first: list[int] = []
            for i in sorted(run, key=lambda i: windows[i].t_start):
                t = windows[i].temperature_c
                if not math.isfinite(t):
                    continue
                lo, hi = min(lo, t), max(hi, t)
                if br >= 0 and t < hi - width_c:  # turned down: cooling from here
                    br, lo = -0.5, t
                elif br <= 0 and t > lo + width_c:  # turned up: heating from here
                    br, hi = 0.5, t
                out[i] = br
                if br == 0.0:
                    first.append(i)
            if first:
                unknown.append(np.array(first, dtype=np.int64))
    return out, unknown


@dataclass(frozen=True)
class Hysteresis:
    """The heating-against-cooling test.

    Attributes
    ----------
    h : ndarray, shape (3,)
        Heating minus cooling offset of the raw output, raw units (the
        heating windows read ``+h/2`` above the model, the cooling ``−h/2``).
    cov : ndarray, shape (3, 3)
        Its covariance: the GLS one, times the residual χ²/dof when that
        exceeds 1 (a model error the branches do not explain).
    chi2 : float
        The F statistic (named for the row it fills): F(3, dof) when the branches agree.
    p_value : float
    n_heating, n_cooling : int
    """

    h: _F
    cov: _F
    chi2: float
    p_value: float
    n_heating: int
    n_cooling: int


def _gls(Z: _F, Vi: _F, e: _F) -> tuple[_F, _F, float] | None:
    """GLS of ``e`` on ``Z``: coefficients, covariance and residual χ² (None: singular)."""
    A = np.einsum("wip,wij,wjq->pq", Z, Vi, Z)
    d = np.sqrt(np.diag(A))
    d[d == 0] = 1.0
    try:
        cov = np.linalg.inv(A / np.outer(d, d)) / np.outer(d, d)
    except np.linalg.LinAlgError:
        return None
    theta = cov @ np.einsum("wip,wij,wj->p", Z, Vi, e)
    r = e - np.einsum("wip,p->wi", Z, theta)
    return theta, cov, float(np.einsum("wi,wij,wj->", r, Vi, r))


def hysteresis_test(e: _F, V: _F, J: _F, dpred_db: _F, b: _F) -> Hysteresis | None:
    """Whether a bias offset between the heating and cooling windows explains the residuals.

    An F test: the drop of the residual χ² when the branch offset ``h`` is
    added to the model, per its 3 parameters, against the residual χ² per
    degree of freedom left. It does not need ``V`` to be the whole truth: a
    model error that the branches do not explain scales both χ² alike.

    Parameters
    ----------
    e : ndarray, shape (W, q)
        Residuals of the fitted model.
    V : ndarray, shape (W, q, q)
        Their noise covariance.
    J : ndarray, shape (W, q, P)
        Jacobian of the prediction over the fitted parameters (refitted with ``h``).
    dpred_db : ndarray, shape (W, q, 3)
        Derivative of the prediction with respect to the bias ``B``.
    b : ndarray, shape (W,)
        :func:`branches`.

    Returns
    -------
    Hysteresis or None
        None unless at least three windows are on each branch and a degree
        of freedom is left.
    """
    n_h, n_c = int(np.sum(b > 0)), int(np.sum(b < 0))
    Z = np.concatenate([J, b[:, None, None] * dpred_db], axis=2)
    dof = e.size - Z.shape[2]
    if n_h < 3 or n_c < 3 or dof < 1:
        return None
    Vi = np.linalg.inv(V)
    without, with_h = _gls(J, Vi, e), _gls(Z, Vi, e)
    if without is None or with_h is None:
        return None
    theta, cov, chi2_1 = with_h
    chi2_0 = without[2]
    F = max(chi2_0 - chi2_1, 0.0) / 3.0 / max(chi2_1 / dof, 1e-300)
    cov_h = cov[-3:, -3:] * max(chi2_1 / dof, 1.0)
    return Hysteresis(theta[-3:], cov_h, float(F), float(stats.f_sf(F, 3, dof)), n_h, n_c)
