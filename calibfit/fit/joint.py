"""Joint thermal fit: all 48 polynomial terms on every static window at once.

Each window ``w`` at its own mean sensor temperature ``T_w`` contributes

- known orientation (rig ``reference`` ``r_w``): three residuals, whitened by
  the window-mean covariance ``Σ_w = L_w·L_wᵀ``,
  ``L_w⁻¹·(v_w − [B_D + B(T_w) − S(T_w)∘(M(T_w)⁻¹·g·r_w)])``;
- unknown orientation: one residual ``(|K(T_w)·(B_D + B(T_w) − v_w)| − g)/σ_w``
  with ``σ_w² = uᵀ·K·Σ_w·Kᵀ·u`` (the variance of the norm to first order,
  re-evaluated at the current estimate between Gauss–Newton passes) and the
  gauge terms ``M_XY, M_XZ, M_YZ`` fixed to 0 at every temperature.

The residuals and their exact Jacobian are evaluated with numpy for all
windows at once: the derivatives with respect to the 12 coefficient values
are those of :mod:`calibfit.fit.fisher` (each window at its own values), and the
chain rule to the 48 terms multiplies them by the powers of ``ΔT_w``. (An
earlier version generated them with casadi, a mapped symbolic window and the
MX Jacobian of the map: building that Jacobian took 9 s and each evaluation
1 s for 3845 windows, 680 MB in all; numpy takes 20 ms per evaluation and a
few MB, the dense 11535×48 Jacobian itself.) The minimum of the sum of
squares is found by Levenberg–Marquardt on column-scaled normal equations. The Laplace
covariance is ``(JᵀJ)⁻¹`` at the solution (the whitened Jacobian), scaled by
χ²/dof only when the χ² test fails. This is the maximum-likelihood estimate
of the thermal model and the right one for ramps, where the windows of one
temperature bin sit at different temperatures.

:func:`thermal_fisher` gives the Fisher information of the 48 terms (the
Cramér–Rao bound) by the independent numpy Jacobians of :mod:`calibfit.fit.fisher`
(in :mod:`calibfit.fit.thermal_fisher`, re-exported here).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from calibfit.core import model
from calibfit.core import stats as stats
from calibfit.core.errors import FitQualityWarning
from calibfit.core.gravity import MG
from calibfit.fit.lm import lm_pass as _lm_pass
from calibfit.fit.scatter import ScatterEstimate, components, reml_tau2, shape_raw, shape_tilt
from calibfit.fit.thermal_fisher import thermal_fisher
from calibfit.windows.static import StaticWindow

__all__ = ["JointFit", "WindowArrays", "fit_joint", "free_terms", "linearised", "thermal_fisher"]

_NC = len(model.COEFF_NAMES)
_NT = _NC * model.N_TERMS
_M_INDEX = ((0, 1), (0, 2), (1, 0), (1, 2), (2, 0), (2, 1))  # M_XY … M_ZY in COEFF_NAMES


@dataclass(frozen=True)
class JointFit:
    """Result of the joint thermal fit.

    Attributes
    ----------
    terms : ndarray, shape (12, 4)
    covariance : ndarray, shape (48, 48)
        Laplace covariance over :data:`calibfit.core.model.TERM_NAMES` (zero rows
        for fixed terms).
    orders : tuple of int
        Polynomial order of each coefficient.
    known : bool
        Known orientation (three residuals per window) or norm residuals.
    chi2 : float
    dof : int
    covariance_scale : float
    n_iterations : int
    converged : bool
    warnings : tuple of str
    scatter : dict
        ``fit.extra_scatter`` of the joint stage: mode, whether on and why, τ in mg.
    arrays : WindowArrays or None
        The windows as fitted (covariances with τ² added when on).
    noise : WindowArrays or None
        The windows with their noise covariances.
    """

    terms: NDArray[np.float64]
    covariance: NDArray[np.float64]
    orders: tuple[int, ...]
    known: bool
    chi2: float
    dof: int
    covariance_scale: float
    n_iterations: int
    converged: bool
    warnings: tuple[str, ...] = field(default=())
    scatter: dict[str, Any] = field(default_factory=dict)
    arrays: WindowArrays | None = None
    noise: WindowArrays | None = None

    @property
    def std(self) -> NDArray[np.float64]:
        """Standard deviation of each term, shape (12, 4)."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0, None)).reshape(_NC, model.N_TERMS)

    def diagnostics(self) -> dict[str, Any]:
        """JSON-ready record of the fit."""
        return {
            "chi2": self.chi2,
            "dof": self.dof,
            "chi2_per_dof": self.chi2 / self.dof if self.dof > 0 else None,
            "covariance_scale": self.covariance_scale,
            "iterations": self.n_iterations,
            "converged": self.converged,
            "residuals": "window-mean (3 per window)" if self.known else "gravity norm",
            "extra_scatter": self.scatter,
        }


def free_terms(orders: Sequence[int], known: bool) -> NDArray[np.int64]:
    """Indices (into the 48 flattened terms) that a fit estimates.

    Parameters
    ----------
    orders : sequence of 12 int
        Polynomial order of each coefficient (−1: not fitted at all).
    known : bool
        False fixes the gauge terms ``M_XY, M_XZ, M_YZ`` to 0.

    Returns
    -------
    ndarray of int
    """
    idx = []
    for i, name in enumerate(model.COEFF_NAMES):
        if not known and name in model.GAUGE_FIXED:
            continue
        idx.extend(i * model.N_TERMS + k for k in range(orders[i] + 1))
    return np.array(idx, dtype=np.int64)


def _powers(dt: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.vander(np.asarray(dt, float), model.N_TERMS, increasing=True)


@dataclass(frozen=True)
class WindowArrays:
    """What the joint fit reads of every window, stacked.

    Attributes
    ----------
    v : ndarray, shape (W, 3)
        Raw window means.
    cov : ndarray, shape (W, 3, 3)
        Their covariances.
    dt : ndarray, shape (W,)
        ΔT of each window, °C.
    g : ndarray, shape (W,)
        Field magnitude of each window (local gravity).
    bd : ndarray, shape (W, 3)
        B_D of each window's recording.
    gr : ndarray, shape (W, 3) or None
        ``g_local · reference`` (known orientation), else None.
    """

    v: NDArray[np.float64]
    cov: NDArray[np.float64]
    dt: NDArray[np.float64]
    g: NDArray[np.float64]
    bd: NDArray[np.float64]
    gr: NDArray[np.float64] | None = None

    @staticmethod
    def of(windows: Sequence[StaticWindow]) -> WindowArrays:
        """Stack ``windows``."""
        return WindowArrays(
            v=np.array([w.mean for w in windows]),
            cov=np.array([w.cov_mean for w in windows]),
            dt=np.array([w.temperature_c for w in windows]) - model.REFERENCE_TEMPERATURE_C,
            g=np.array([w.g_local for w in windows]),
            bd=np.array([w.b_d for w in windows]),
            gr=np.array([w.g_local * w.reference for w in windows])
            if all(w.reference is not None for w in windows) else None,
        )


def _values(theta: NDArray[np.float64], P: NDArray[np.float64]) -> NDArray[np.float64]:
    """The 12 coefficient values at every window's temperature, shape (W, 12)."""
    return P @ theta.reshape(_NC, model.N_TERMS).T


def _residuals_known(
    theta: NDArray[np.float64], d: WindowArrays, P: NDArray[np.float64],
    gr: NDArray[np.float64], wh: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Whitened residuals (W·3,) and their Jacobian (W·3, 48), known orientation.

    The per-window Jacobian with respect to the 12 values is that of
    :func:`calibfit.fit.fisher.jacobian_known`, evaluated for all windows at once
    (each at its own coefficient values); the chain rule to the 48 terms is a
    product with the powers of ΔT.
    """
    vals = _values(theta, P)
    M, S, B = model.unpack(vals)
    Minv = np.linalg.inv(M)  # (W,3,3)
    u = np.einsum("wij,wj->wi", Minv, gr)  # M⁻¹·g·r
    pred = d.bd + B - S * u
    res = np.einsum("wij,wj->wi", wh, d.v - pred)
    W = vals.shape[0]
    jac = np.zeros((W, 3, _NC))  # d pred / d values
    SMinv = S[:, :, None] * Minv
    for k, (a, b) in enumerate(_M_INDEX):
        jac[:, :, k] = SMinv[:, :, a] * u[:, b, None]
    for j in range(3):
        jac[:, j, 6 + j] = -u[:, j]
        jac[:, j, 9 + j] = 1.0
    jr = -np.einsum("wij,wjc->wic", wh, jac)  # d res / d values
    J = (jr[:, :, :, None] * P[:, None, None, :]).reshape(W * 3, _NT)
    return res.reshape(-1), J


def _residuals_norm(
    theta: NDArray[np.float64], d: WindowArrays, P: NDArray[np.float64],
    sd: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Norm residuals (W,) and their Jacobian (W, 48), unknown orientation.

    The per-window Jacobian is that of :func:`calibfit.fit.fisher.jacobian_norm`,
    for all windows at once.
    """
    vals = _values(theta, P)
    M, S, B = model.unpack(vals)
    K = model.k_from_ms(M, S)
    w = d.bd + B - d.v
    a = np.einsum("wij,wj->wi", K, w)
    norm = np.linalg.norm(a, axis=1)
    u = a / norm[:, None]
    jac = np.zeros((vals.shape[0], _NC))
    for k, (i, j) in enumerate(_M_INDEX):
        jac[:, k] = u[:, i] * w[:, j] / S[:, j]
    jac[:, 6:9] = -np.einsum("wi,wij->wj", u, M) * w / S**2
    jac[:, 9:12] = np.einsum("wi,wij->wj", u, K)
    res = (norm - d.g) / sd
    J = (jac / sd[:, None])[:, :, None] * P[:, None, :]
    return res, J.reshape(vals.shape[0], _NT)


def _norm_sd(theta: NDArray[np.float64], d: WindowArrays,
             P: NDArray[np.float64]) -> NDArray[np.float64]:
    """First-order standard deviation of each window's specific-force norm."""
    M, S, B = model.unpack(_values(theta, P))  # (W, 12): each window at its own ΔT
    K = model.k_from_ms(M, S)
    a = np.einsum("wij,wj->wi", K, d.bd + B - d.v)
    u = a / np.linalg.norm(a, axis=1, keepdims=True)
    dv = -np.einsum("wi,wij->wj", u, K)
    return np.sqrt(np.einsum("wi,wij,wj->w", dv, d.cov, dv))


def _laplace(r: NDArray[np.float64], J: NDArray[np.float64], free: NDArray[np.int64], *,
             chi2_p_warn: float, scale_covariance: bool, chi2: float | None = None
             ) -> tuple[NDArray[np.float64], float, int, float, list[str]]:
    """The 48×48 Laplace covariance ``(JᵀJ)⁻¹`` (scaled by χ²/dof when the χ² test fails).

    ``chi2`` is the statistic tested (default ``r·r``; against the noise alone
    when ``r`` is weighted with an extra scatter). Returns (covariance, χ²,
    dof, scale, notes).
    """
    D = np.sqrt(np.sum(J**2, axis=0))
    D[D == 0] = 1.0
    Js = J / D
    cov_free = np.linalg.inv(Js.T @ Js) / np.outer(D, D)
    dof = int(r.size - free.size)
    chi2 = float(r @ r) if chi2 is None else chi2
    scale = 1.0
    notes = []
    if dof > 0 and stats.chi2_sf(chi2, dof) < chi2_p_warn:
        notes.append(f"joint thermal fit: residuals sit above the noise (χ²/dof = "
                     f"{chi2 / dof:.3g}); temperature lag, hysteresis, or a model order too low?")
        if scale_covariance:
            scale = chi2 / dof
    cov = np.zeros((_NT, _NT))
    cov[np.ix_(free, free)] = 0.5 * (cov_free + cov_free.T) * scale
    return cov, chi2, dof, scale, notes


def _solve(d: WindowArrays, theta: NDArray[np.float64], P: NDArray[np.float64],
           free: NDArray[np.int64], known: bool, max_iterations: int
           ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], int, bool]:
    """The weighted fit with the covariances of ``d``: (θ, r, J, iterations, converged)."""
    it_total = 0
    if known:
        gr = d.gr
        assert gr is not None  # known orientation: every window has a reference
        wh = np.linalg.inv(np.linalg.cholesky(d.cov))  # (W,3,3) L⁻¹

        def evaluate(th: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
            r, J = _residuals_known(th, d, P, gr, wh)
            return r, J[:, free]

    for _ in range(1 if known else 3):
        if not known:
            sd = _norm_sd(theta, d, P)  # re-weighted between passes

            def evaluate(th: NDArray[np.float64], sd: NDArray[np.float64] = sd
                         ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
                r, J = _residuals_norm(th, d, P, sd)
                return r, J[:, free]

        theta, r, J, n_it, converged = _lm_pass(evaluate, theta, free, max_iterations)
        it_total += n_it
    return theta, r, J, it_total, converged


def linearised(fit: JointFit, *, noise: bool = False
               ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64],
                          NDArray[np.float64]]:
    """Residuals, covariance, Jacobian and bias columns of every window at the fit.

    ``noise``: the covariance of the noise alone (else as fitted, with τ²).

    Returns
    -------
    e : ndarray, shape (W, q)
        Unwhitened residuals (raw window means, or the norm in m/s²).
    V : ndarray, shape (W, q, q)
        Their covariance: as fitted (extra scatter included when on), or the noise.
    J : ndarray, shape (W, q, F)
        Derivative over the F free terms.
    dB : ndarray, shape (W, q, 3)
        Derivative over the three bias values (their constant terms' columns).
    """
    assert fit.arrays is not None and fit.noise is not None  # set by fit_joint
    d = fit.noise if noise else fit.arrays
    free = free_terms(fit.orders, fit.known)
    e, J, V = _unwhitened(fit.terms.reshape(-1), d, _powers(d.dt), fit.known, free)
    cols = [int(np.flatnonzero(free == (9 + j) * model.N_TERMS)[0]) for j in range(3)]
    return e, V, J, J[:, :, cols]


def _unwhitened(theta: NDArray[np.float64], d: WindowArrays, P: NDArray[np.float64],
                known: bool, free: NDArray[np.int64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """(e, J, V): unwhitened residuals (W, q), Jacobian (W, q, F) and covariance (W, q, q)."""
    W = d.v.shape[0]
    if known:
        assert d.gr is not None  # known orientation: every window has a reference
        C = np.linalg.cholesky(d.cov)
        r, J = _residuals_known(theta, d, P, d.gr, np.linalg.inv(C))
        e = np.einsum("wij,wj->wi", C, r.reshape(W, 3))
        return e, np.einsum("wij,wjp->wip", C, J[:, free].reshape(W, 3, -1)), d.cov
    sd = _norm_sd(theta, d, P)
    r, J = _residuals_norm(theta, d, P, sd)
    return (r * sd)[:, None], (J[:, free] * sd[:, None])[:, None, :], (sd**2)[:, None, None]


def _reml(theta: NDArray[np.float64], d: WindowArrays, P: NDArray[np.float64], known: bool,
          free: NDArray[np.int64]) -> ScatterEstimate:
    """REML τ² (:mod:`calibfit.fit.scatter`) at θ, ``d`` holding the noise alone."""
    e, J, V = _unwhitened(theta, d, P, known, free)
    if not known:
        return reml_tau2(e, J, V, np.ones((e.shape[0], 1, 1)))
    vals = _values(theta, P)
    assert d.gr is not None  # known orientation: every window has a reference
    return reml_tau2(e, J, V, shape_raw(vals), *shape_tilt(vals, d.gr))


def _reason(mode: str, p: float, p_warn: float, dof: int) -> str:
    if mode == "off":
        return "off (--extra-scatter off)"
    if dof <= 0:
        return "no degree of freedom to estimate it"
    if mode == "on":
        return "on (--extra-scatter on)"
    if p < p_warn:
        return f"the χ² test rejects (p = {p:.2g} < {p_warn:g})"
    return f"the χ² test passes (p = {p:.2g} ≥ {p_warn:g})"


def fit_joint(
    windows: Sequence[StaticWindow],
    init_terms: NDArray[np.float64],
    orders: Sequence[int],
    *,
    known: bool,
    chi2_p_warn: float = 1e-3,
    scale_covariance: bool = True,
    max_iterations: int = 60,
    scatter: str = "auto",
) -> JointFit:
    """Maximum-likelihood fit of all thermal terms on every static window.

    Parameters
    ----------
    windows : sequence of StaticWindow
        Every static window, each at its own mean temperature.
    init_terms : ndarray, shape (12, 4)
        Start (the two-stage solution, or constant terms of one tumble fit).
    orders : sequence of 12 int
        Polynomial order of each coefficient; higher terms are fixed to 0.
    known : bool
        Known orientation (every window has a reference) or not.
    chi2_p_warn : float
        Warn (and, with ``scale_covariance``, inflate the covariance by
        χ²/dof) when the χ² test's p-value is below this.
    scale_covariance : bool
    max_iterations : int
        Per Gauss–Newton pass (one with known orientation, three re-weighted
        passes without).
    scatter : {'auto', 'on', 'off'}
        The extra scatter τ of every window (:mod:`calibfit.fit.scatter`):
        estimated by REML and the fit weighted again ('auto': when the χ²
        test against the noise rejects at ``chi2_p_warn``); the covariance
        is then not scaled by χ²/dof.

    Returns
    -------
    JointFit
    """
    windows = tuple(windows)
    d = WindowArrays.of(windows)
    free = free_terms(orders, known)
    theta = np.array(init_terms, float).reshape(-1).copy()
    mask = np.zeros(_NT, bool)
    mask[free] = True
    theta[~mask] = 0.0
    P = _powers(d.dt)  # (W, 4)
    it_total = 0
    theta, r, J, n_it, converged = _solve(d, theta, P, free, known, max_iterations)
    it_total += n_it
    chi2_noise, tau = float(r @ r), None
    dof0 = int(r.size - free.size)
    p0 = float(stats.chi2_sf(chi2_noise, dof0)) if dof0 > 0 else float("nan")
    noise = d
    if dof0 > 0 and (scatter == "on" or (scatter == "auto" and p0 < chi2_p_warn)):
        for _ in range(3):  # REML τ² at the current solution, then the weighted fit again
            tau = est = _reml(theta, noise, P, known, free)
            d = replace(noise, cov=noise.cov + est.shape(_values(theta, P), d.gr))
            theta, r, J, n_it, converged = _solve(d, theta, P, free, known, max_iterations)
            it_total += n_it
    cov, chi2, dof, scale, notes = _laplace(r, J, free, chi2_p_warn=chi2_p_warn,
                                            scale_covariance=scale_covariance and tau is None,
                                            chi2=chi2_noise)
    if tau is not None and notes:
        tilt = (f" and an orientation scatter τ_t = {tau.tilt / MG:.3g} mg" if tau.tilt2 > 0
                else "")
        notes[0] += (f"; an extra scatter τ = {tau.tau / MG:.3g} mg per window{tilt} was "
                     "estimated and added to the weights and the covariance (fit.extra_scatter)")
    if not converged:
        notes.append("joint thermal fit: Levenberg–Marquardt did not converge")
    for msg in notes:
        warnings.warn(msg, FitQualityWarning, stacklevel=2)
    return JointFit(
        terms=theta.reshape(_NC, model.N_TERMS),
        covariance=cov,
        orders=tuple(int(o) for o in orders),
        known=known,
        chi2=chi2,
        dof=dof,
        covariance_scale=scale,
        n_iterations=it_total,
        converged=converged,
        warnings=tuple(notes),
        scatter={"mode": scatter, "on": tau is not None,
                 "reason": _reason(scatter, p0, chi2_p_warn, dof0),
                 **components(tau, MG),
                 "chi2_p_value": None if np.isnan(p0) else p0},
        arrays=d,
        noise=noise,
    )
